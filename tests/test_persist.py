"""Designs and controllers saved to a file and loaded back (``save`` / ``dobsym.load``)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

import dobsym
from dobsym import DesignError, ModelError
from dobsym._persist import _digest
from dobsym.examples.maglev_study import controllers as maglev_controllers

TS = 1e-3


def _maglev_kalman():
    case = dobsym.examples.maglev()
    design = dobsym.dobc(case.model, gamma=0.1, R=1.0, r=2, Ts=TS)
    eso = dobsym.ESO(case.model, 2)
    gain = eso.kalman(Q_w=1e6 * np.eye(3), R_v=1e-6 * np.eye(3), Ts=TS)
    return dobsym.controller(design, eso, gain)


def _motor():
    return dobsym.DisturbedModel(
        A=[[0, 1, 0], [0, -10, 1], [0, -0.02, -2]], Bu=[[0], [0], [2]],
        Bw=[[0, 0], [-100, 0], [0, 2]], Cy=[[1, 0, 0], [0, 0, 1]], Cz=[[1, 0, 0]])


def _servo(reference):
    # a DC motor servo (not in the thesis): tracking, limits, rate limit, an operating point
    motor = _motor()
    servo = dobsym.dobc(motor, gamma=1e-3, R=1.0, r=1, Ts=TS, reference=True)
    eso = dobsym.ESO(motor, 1)
    gain = eso.place([-40, -47, -53, -60, -67, -73, -80], Ts=TS, form="current")
    ref = dobsym.reference_filter(1, 20.0, TS) if reference == "filter" else reference
    return dobsym.controller(servo, eso, gain, reference=ref, u_min=-12.0, u_max=12.0,
                             rate_limit=200.0, u_op=[0.5], x_op=[0.1, 0.0, 0.25])


def _predictor():
    case = dobsym.examples.delayed_oscillator(delay=0.5, Omega=0.5)
    pred = dobsym.dobp(case.model, 0.5, r=3)
    eso = dobsym.ESO(case.model, 3)
    return dobsym.predictor_controller(pred, eso, eso.bandwidth(3.0), [[-45.0, -18.0]],
                                       Ts=0.05, method="foh")


def _continuous():
    return maglev_controllers(dobsym.examples.maglev())["dobc_r2"]


KINDS = {
    "continuous": _continuous,
    "sampled_kalman": _maglev_kalman,
    "tracking_filter": lambda: _servo("filter"),
    "tracking_derivatives": lambda: _servo("derivatives"),
    "predictor": _predictor,
}


def _arrays(obj, prefix=""):
    """Every numeric array reachable from the controller's public fields (two levels)."""
    out = {}
    for name in ("K", "L", "u_min", "u_max", "rate_limit", "Ts"):
        v = getattr(obj, name, None)
        if v is not None:
            out[prefix + name] = np.asarray(v, dtype=float)
    for sub in ("design", "operating_point", "discrete"):
        s = getattr(obj, sub, None)
        if s is None:
            continue
        for k, v in vars(s).items() if hasattr(s, "__dict__") else ():
            if isinstance(v, np.ndarray) and v.dtype.kind in "fc":
                out[f"{prefix}{sub}.{k}"] = v
    return out


def _trace(ctrl, steps=50, seed=3):
    """u and the state of ``ctrl.step`` over a seeded random measurement sequence."""
    if ctrl.Ts is None:
        x = np.zeros(ctrl.eso.l)
        return np.concatenate([np.ravel(ctrl.rhs(x, np.ones(ctrl.eso.p), np.ones(ctrl.eso.m)))])
    rng = np.random.default_rng(seed)
    eta = np.zeros(ctrl.state_size) + 0.01
    u = np.zeros(ctrl.eso.m)
    rows = []
    for _ in range(steps):
        y = rng.standard_normal(ctrl.eso.p) * 1e-3
        args = [eta, y, u]
        if getattr(ctrl, "reference", None) is not None:
            args.append(np.full(ctrl.reference.size, 0.3))
        eta, u = (np.asarray(a, dtype=float).ravel() for a in ctrl.step(*args))
        rows.append(np.concatenate([eta, u]))
    return np.array(rows)


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_a_controller_reloads_bit_for_bit(kind, tmp_path):
    ctrl = KINDS[kind]()
    path = ctrl.save(tmp_path / f"{kind}.json")
    back = dobsym.load(path)
    assert type(back) is type(ctrl)
    a, b = _arrays(ctrl), _arrays(back)
    assert sorted(a) == sorted(b)
    for name in a:
        assert a[name].shape == b[name].shape and np.array_equal(a[name], b[name],
                                                                 equal_nan=True), name
    assert np.array_equal(_trace(ctrl), _trace(back))
    if ctrl.Ts is not None:
        assert back.spectral_radius == ctrl.spectral_radius
    # the file is human-readable JSON that names what it holds
    doc = json.loads(path.read_text())
    assert doc["format"] == "dobsym" and doc["version"] == 1 and doc["kind"] in (
        "controller", "predictor_controller")


@pytest.mark.parametrize("sampled", [False, True])
def test_a_design_reloads_bit_for_bit(sampled, tmp_path):
    case = dobsym.examples.maglev()
    design = dobsym.dobc(case.model, gamma=0.1, R=1.0, r=2, Ts=TS if sampled else None)
    path = design.save(tmp_path / "design.json")
    back = dobsym.load(path)
    assert dobsym.save(design, tmp_path / "again.json").read_text() == path.read_text()
    for name in ("Kx", "Kv", "S", "Acl", "Phi", "K", "R"):
        assert np.array_equal(getattr(back, name), getattr(design, name)), name
    assert all(np.array_equal(x, y) for x, y in zip(back.Kw, design.Kw, strict=True))
    assert (back.Ts, back.gamma, back.r) == (design.Ts, design.gamma, design.r)
    if not sampled:  # the methods that use the LU factors work on the reloaded design
        assert back.truncation_bound(1.0) == design.truncation_bound(1.0)


def _rewrite(path, edit, *, redigest):
    doc = json.loads(path.read_text())
    edit(doc["payload"])
    if redigest:
        doc["sha256"] = _digest(doc)
    path.write_text(json.dumps(doc))


def _scale_gain(payload, factor):
    data = payload["gain"]["L"]["data"]
    data[0] = data[0] * factor


def test_an_edited_file_is_refused(tmp_path):
    ctrl = _maglev_kalman()
    path = ctrl.save(tmp_path / "ctrl.json")
    _rewrite(path, lambda p: _scale_gain(p, 1.0 + 1e-9), redigest=False)
    with pytest.raises(ModelError, match="modified after dobsym wrote it"):
        dobsym.load(path)


def test_an_edited_gain_with_a_recomputed_digest_is_recertified(tmp_path):
    # a forger can recompute the digest; the reload re-certifies the sampled loop, so a gain
    # that breaks it is refused all the same
    ctrl = _maglev_kalman()
    path = ctrl.save(tmp_path / "ctrl.json")
    _rewrite(path, lambda p: _scale_gain(p, -50.0), redigest=True)
    with pytest.raises(DesignError, match="spectral radius"):
        dobsym.load(path)


def test_an_edited_design_gain_is_refused(tmp_path):
    ctrl = _servo("filter")
    path = ctrl.save(tmp_path / "ctrl.json")

    def edit(p):
        p["design"]["Kx"]["data"][0] *= 1.001

    _rewrite(path, edit, redigest=True)
    with pytest.raises(ModelError, match="not a design of the stored model"):
        dobsym.load(path)


def test_files_that_are_not_dobsym_designs_are_refused(tmp_path):
    bad = {
        "not_json.json": "{not json",
        "other.json": json.dumps({"hello": 1}),
        "future.json": json.dumps({"format": "dobsym", "version": 99}),
        "nan.json": '{"format": "dobsym", "version": 1, "x": NaN}',
    }
    for name, text in bad.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(ModelError, match=str(tmp_path / name)):
            dobsym.load(tmp_path / name)
    with pytest.raises(ModelError, match="cannot be read"):
        dobsym.load(tmp_path / "missing.json")
    with pytest.raises(ModelError, match="path must be a str"):
        dobsym.load(3)


def test_save_never_overwrites_a_file_it_did_not_write(tmp_path):
    ctrl = _maglev_kalman()
    mine = tmp_path / "notes.json"
    mine.write_text("my notes")
    with pytest.raises(ModelError, match="exists: not overwritten"):
        ctrl.save(mine)
    with pytest.raises(ModelError, match="is not a dobsym design file: not overwritten"):
        ctrl.save(mine, overwrite=True)
    assert mine.read_text() == "my notes"
    path = ctrl.save(tmp_path / "c.json")
    ctrl.save(path, overwrite=True)  # its own file: replaced
    with pytest.raises(ModelError, match="only a DOBC design"):
        dobsym.save(object(), tmp_path / "x.json")


@pytest.mark.skipif(not hasattr(os, "getuid"), reason="POSIX permissions")
def test_a_file_others_can_write_is_not_loaded(tmp_path):
    path = _maglev_kalman().save(tmp_path / "c.json")
    path.chmod(0o666)
    with pytest.raises(ModelError, match="writable by others"):
        dobsym.load(path)
