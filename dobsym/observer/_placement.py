"""Pole placement for the high-order ESO of thesis Sec. 3.4: the gains L of (3.17a) that put
eig(A_bar - L C_bar) of the error dynamics (3.19) at requested poles, and the check of every
placement (achieved against requested poles).

Private: :meth:`dobsym.ESO.place` and :meth:`dobsym.ESO.bandwidth` are the public way in, and
wrap what is placed here in an :class:`dobsym.ObserverGain`. This module works on the ESO's
matrices and never imports :mod:`dobsym.observer` at run time.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import ArrayLike

from ..errors import DesignError, ModelError

if TYPE_CHECKING:
    from ._eso import ESO


# --- the placements --------------------------------------------------------------------------

_POLE_TOL = 1e-9


def _check_poles(name: str, poles: ArrayLike, count: int) -> np.ndarray:
    """Poles as a complex vector of ``count`` entries, closed under conjugation."""
    if isinstance(poles, str | bytes) or np.asarray(poles).dtype.kind in "USV":
        raise ModelError(f"{name} must be a vector of complex numbers; got {poles!r:.60}")
    try:
        lam = np.asarray(poles, dtype=complex).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{name} must be a vector of complex numbers ({exc})") from exc
    if np.ndim(poles) > 1 and np.asarray(poles).ndim > 1 and 1 not in np.shape(poles):
        raise ModelError(f"{name} must be a vector; got shape {np.shape(poles)}")
    if lam.size != count:
        raise ModelError(f"{name} must have {count} entries (the observer order); got "
                         f"{lam.size}")
    if not np.all(np.isfinite(lam)):
        raise ModelError(f"{name} must be finite; got {lam}")
    scale = np.maximum(1.0, np.abs(lam))
    lam = np.where(np.abs(lam.imag) <= _POLE_TOL * scale, lam.real + 0j, lam)
    upper = [k for k in range(lam.size) if lam[k].imag > 0]
    lower = [k for k in range(lam.size) if lam[k].imag < 0]
    out = [complex(z.real) for z in lam if z.imag == 0]
    for k in upper:
        if not lower:
            raise ModelError(f"{name} must be closed under complex conjugation: "
                             f"{lam[k]:.6g} has no conjugate")
        d = [abs(lam[j] - np.conj(lam[k])) for j in lower]
        j = int(np.argmin(d))
        if d[j] > 1e-8 * scale[k]:
            raise ModelError(f"{name} must be closed under complex conjugation: "
                             f"{lam[k]:.6g} has no conjugate")
        z = 0.5 * (lam[k] + np.conj(lam[lower.pop(j)]))
        out += [z, np.conj(z)]
    if lower:
        raise ModelError(f"{name} must be closed under complex conjugation: "
                         f"{lam[lower[0]]:.6g} has no conjugate")
    return np.array(out, dtype=complex)


def _is_nested(poles: ArrayLike) -> bool:
    if isinstance(poles, np.ndarray):
        return poles.ndim == 2 and poles.shape[0] > 1 and poles.shape[1] > 1
    if isinstance(poles, list | tuple):
        return any(isinstance(g, list | tuple | np.ndarray) for g in poles)
    return False


def _as_list(poles: ArrayLike, channels: int) -> list:
    groups = list(cast("Iterable[Any]", poles))  # _is_nested(poles): a list/tuple/2-D array
    if len(groups) != channels:
        raise ModelError(f"poles given per channel must have {channels} groups (one per "
                         f"state channel); got {len(groups)}")
    return groups


def _decoupled_channels(eso: ESO) -> tuple[list[int], dict[int, tuple[int, float]]]:
    """Channel sizes per state and the disturbance (index, gain) entering each state."""
    mdl = eso.model
    n, q = mdl.n, mdl.q
    why = None
    if mdl.p != n:
        why = f"it needs every state measured (p = n); here p = {mdl.p}, n = {n}"
    elif np.linalg.cond(mdl.Cy) > 1e10:
        why = "it needs an invertible Cy (every state measured)"
    chans: dict[int, tuple[int, float]] = {}
    if why is None:
        tol = 1e-12 * max(1.0, float(np.max(np.abs(mdl.Bw))))
        for j in range(q):
            rows = np.flatnonzero(np.abs(mdl.Bw[:, j]) > tol)
            if rows.size != 1:
                why = (f"it needs each disturbance to enter one state only; disturbance {j} "
                       f"enters {rows.size} states")
                break
            i = int(rows[0])
            if i in chans:
                why = f"state {i} receives two disturbances ({chans[i][0]} and {j})"
                break
            chans[i] = (j, float(mdl.Bw[i, j]))
    if why is not None:
        raise DesignError(f"structure='decoupled' does not apply to this model: {why}; use "
                          "structure='full'")
    sizes = [1 + (eso.r + 1) * (i in chans) for i in range(n)]
    return sizes, chans


def _deal(lam: np.ndarray, sizes: list[int]) -> list[np.ndarray]:
    """Deal real poles and conjugate pairs to channels of the given sizes (balanced)."""
    atoms = [[z] for z in lam if z.imag == 0] + [[z, np.conj(z)] for z in lam if z.imag > 0]
    atoms.sort(key=lambda a: (-abs(a[0]), a[0].real, a[0].imag))
    reals_left = sum(len(a) == 1 for a in atoms)
    rem = list(sizes)
    if reals_left < sum(k % 2 for k in rem):
        raise DesignError(
            f"cannot deal the poles to the decoupled channels of sizes {sizes}: each channel "
            f"of odd size needs a real pole, and only {reals_left} of the poles are real"
        )
    groups: list[list[complex]] = [[] for _ in sizes]
    sums = [0.0] * len(sizes)
    for a in atoms:
        s = len(a)
        best = None
        for i, k in enumerate(rem):
            if k < s:
                continue
            after = rem[:i] + [k - s] + rem[i + 1:]
            if reals_left - (s == 1) < sum(v % 2 for v in after):
                continue
            key = (-k / sizes[i], sums[i], i)
            if best is None or key < best[0]:
                best = (key, i)
        if best is None:  # pragma: no cover - excluded by the parity check above
            raise DesignError(f"cannot deal the poles to channels of sizes {sizes}")
        i = best[1]
        groups[i] += a
        rem[i] -= s
        sums[i] += s * abs(a[0])
        reals_left -= s == 1
    return [np.array(g, dtype=complex) for g in groups]


def _place_decoupled(eso: ESO, groups: list[np.ndarray]) -> np.ndarray:
    sizes, chans = _decoupled_channels(eso)
    n, q = eso.n, eso.q
    M = np.zeros((eso.l, n))
    for i, (g, k) in enumerate(zip(groups, sizes, strict=True)):
        if g.size != k:
            raise ModelError(f"channel {i} needs {k} poles; got {g.size}")
        c = np.real(np.poly(g))
        M[i, i] = -c[1]
        if i in chans:
            j, b = chans[i]
            for d in range(eso.r + 1):
                M[n + d * q + j, i] = -c[d + 2] / b
    # (A_bar - L C_bar)[:, :n] = M, i.e. L Cy = A_bar[:, :n] - M (Cy invertible).
    return np.linalg.solve(eso.model.Cy.T, (eso.A[:, :n] - M).T).T


def _obsv(A: np.ndarray, C: np.ndarray) -> np.ndarray:
    C = np.atleast_2d(C)
    rows = [C]
    for _ in range(A.shape[0] - 1):
        rows.append(rows[-1] @ A)
    return np.vstack(rows)


def _balance(A: np.ndarray) -> np.ndarray:
    import scipy.linalg

    _, (s, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    return s


def _balanced_obsv(A: np.ndarray, C: np.ndarray) -> np.ndarray:
    s = _balance(A)
    return _obsv(A * s[None, :] / s[:, None], np.atleast_2d(C) * s)


def _place_siso(A: np.ndarray, C: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """Ackermann's formula L = p(A) O^{-1} e_l on the balanced realisation (any multiplicity)."""
    s = _balance(A)
    Ab = A * s[None, :] / s[:, None]
    Cb = C * s
    l = A.shape[0]
    O = _obsv(Ab, Cb)
    if np.linalg.matrix_rank(O) < l:
        raise DesignError("(A_bar, C_bar) is not observable from this output")
    c = np.real(np.poly(lam))
    pA = np.zeros_like(Ab)
    for ck in c:  # Horner: p(A) = (((A + c1) A + c2) A ...)
        pA = pA @ Ab + ck * np.eye(l)
    e = np.zeros(l)
    e[-1] = 1.0
    Lb = pA @ np.linalg.solve(O, e)
    return (s * Lb).reshape(l, 1)


def _place_mimo(A: np.ndarray, C: np.ndarray, lam: np.ndarray) -> np.ndarray:
    import scipy.signal

    p = C.shape[0]
    vals, counts = np.unique(np.round(lam, 9), return_counts=True)
    if counts.max() > p:
        z = complex(vals[int(np.argmax(counts))])
        zs = f"{z.real:.6g}" if z.imag == 0 else f"{z:.6g}"
        raise DesignError(
            f"structure='full' cannot place the pole {zs} {counts.max()} times with "
            f"p = {p} outputs (multiplicity at most rank(C_bar) = {p}); use distinct poles, "
            "structure='decoupled' or bandwidth()"
        )
    try:
        with warnings.catch_warnings():
            # YT's "convergence not reached" concerns its robustness criterion only; the poles
            # are placed (checked below).
            warnings.simplefilter("ignore", UserWarning)
            res = scipy.signal.place_poles(A.T, C.T, lam, method="YT", maxiter=100)
    except ValueError as exc:
        raise DesignError(f"pole placement failed: {exc}") from exc
    return np.asarray(res.gain_matrix).T  # the poles are checked by _gain


# --- the check of every placement -------------------------------------------------------------

_PLACE_RTOL = 1e-6  # relative tolerance on a simple pole (of max(1, the largest modulus))
_CLUSTER = 1e-3  # poles within this fraction of the largest modulus count as repeated


def _check_placement(A: np.ndarray, C: np.ndarray, L: np.ndarray, lam: np.ndarray,
                     how: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Check what a placement placed: (L, the achieved poles matched to the requested ones, the
    requested poles), read-only, for :class:`dobsym.ObserverGain` (``how`` names the
    construction in the messages).

    L must be finite, and each requested pole must be matched (one-to-one, by a minimum-cost
    assignment) by an achieved eigenvalue of A_bar - L C_bar within ``tol = 1e-6 max(1, S)``,
    S the largest requested modulus. Requested poles closer than 1e-3 S (chained) form a
    cluster of k, a k-fold root whose achieved copies spread by nature: a polynomial correct
    to a relative 1e-6 in its coefficients has its k-fold roots within 2 (1e-6)^(1/k) S (the
    binomial coefficients of (s - z)^k sum to 2^k). Each copy may lie that far, and the
    cluster's mean, which is well-conditioned, must lie within ``tol`` of the requested mean.
    DesignError names the missed pole and where it landed.
    """
    import scipy.optimize
    import scipy.sparse.csgraph

    L = np.array(L, dtype=float)
    if not np.all(np.isfinite(L)):
        raise DesignError(f"{how} failed: L has NaN or Inf entries (shape {L.shape})")
    with np.errstate(over="ignore", invalid="ignore"):
        F = A - L @ C
    if not np.all(np.isfinite(F)):
        raise DesignError(f"{how} failed: A_bar - L C_bar overflows (L too large, max |L| = "
                          f"{float(np.max(np.abs(L), initial=0.0)):.3g})")
    got = np.linalg.eigvals(F)
    lam = np.asarray(lam, dtype=complex)
    S = float(np.max(np.abs(lam), initial=0.0))
    tol = _PLACE_RTOL * max(1.0, S)
    near = np.abs(lam[:, None] - lam[None, :]) <= _CLUSTER * S
    _, label = scipy.sparse.csgraph.connected_components(near, directed=False)
    mult = np.bincount(label)[label]
    tols = np.where(mult > 1, np.maximum(tol, 2.0 * _PLACE_RTOL ** (1.0 / mult) * (S or 1.0)),
                    tol)
    dist = np.abs(lam[:, None] - got[None, :])
    rows, cols = scipy.optimize.linear_sum_assignment(dist)
    matched = np.empty_like(got)
    matched[rows] = got[cols]
    err = np.abs(matched - lam)
    bad = np.flatnonzero(err > tols)
    if bad.size:
        i = int(bad[np.argmax(err[bad] / tols[bad])])
        times = f" (requested {mult[i]} times)" if mult[i] > 1 else ""
        raise DesignError(
            f"{how} missed the pole {_fmt_pole(lam[i])}{times}: it was placed at "
            f"{_fmt_pole(matched[i])} (error {err[i]:.3g} > tolerance {tols[i]:.3g}); L is "
            "too ill-conditioned for these poles to survive rounding (spread the poles less, "
            "lower r, or use another structure)"
        )
    for c in np.unique(label[mult > 1]):
        group = label == c
        mean = complex(np.mean(matched[group]))
        want = complex(np.mean(lam[group]))
        if abs(mean - want) > tol:
            z = lam[np.flatnonzero(group)[0]]
            raise DesignError(
                f"{how} missed the pole {_fmt_pole(z)} (requested {int(group.sum())} times): "
                f"its achieved copies average {_fmt_pole(mean)} (error {abs(mean - want):.3g} "
                f"> tolerance {tol:.3g})"
            )
    requested = lam.real.copy() if not np.any(lam.imag) else lam.copy()
    if not np.any(matched.imag):
        matched = matched.real.copy()
    for arr in (L, matched, requested):
        arr.flags.writeable = False
    return L, matched, requested


def _fmt_pole(z: complex) -> str:
    z = complex(z)
    return f"{z.real:.6g}" if z.imag == 0 else f"{z:.6g}"
