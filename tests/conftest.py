"""Shared fixtures: the thesis' canonical plants."""

from __future__ import annotations

import os

# Small LAPACK calls (expm, lu_solve) are much slower with a threaded OpenBLAS on a loaded
# 2-core machine; one thread per process keeps the suite fast. Set before numpy is imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

import matplotlib  # noqa: E402
import pytest  # noqa: E402

matplotlib.use("Agg")

import _roundoff  # noqa: E402

import dobsym  # noqa: E402


def pytest_addoption(parser):
    parser.addoption(
        "--roundoff", type=int, default=None, metavar="SEED",
        help="perturb the matrices of every DisturbedModel by seeded relative round-off "
             "(1e-14; tests/_roundoff.py): run as pytest -m numerics --roundoff 1")


def pytest_configure(config):
    seed = config.getoption("--roundoff")
    if seed is not None:
        _roundoff.install(seed)


def pytest_report_header(config):
    seed = _roundoff.active_seed()
    lines = [f"dobsym round-off harness: {'off' if seed is None else f'seed {seed}, 1e-14'}"]
    try:
        from threadpoolctl import threadpool_info

        for lib in threadpool_info():
            lines.append(f"BLAS: {lib.get('internal_api')} {lib.get('version')} "
                         f"kernel {lib.get('architecture')} ({lib.get('num_threads')} threads)")
    except ImportError:
        pass
    return lines


@pytest.fixture(scope="session", autouse=True)
def _dobsym_cache(tmp_path_factory):
    """The compiled loops of this session in a private folder (dobsym.simulation._jitcache),
    not in the user's cache; subprocesses inherit it."""
    old = os.environ.get("DOBSYM_CACHE")
    os.environ["DOBSYM_CACHE"] = str(tmp_path_factory.mktemp("dobsym_cache"))
    yield
    if old is None:
        os.environ.pop("DOBSYM_CACHE", None)
    else:
        os.environ["DOBSYM_CACHE"] = old


@pytest.fixture(scope="session")
def maglev_case():
    return dobsym.examples.maglev()


@pytest.fixture(scope="session")
def glucose_case():
    return dobsym.examples.glucose()


@pytest.fixture(scope="session")
def maglev_design(maglev_case):
    # thesis Sec. 3.5.2: gamma = 0.1, R = 1, C1 = I3, r = 2
    return dobsym.dobc(maglev_case.model, gamma=0.1, R=1.0, r=2)


@pytest.fixture(scope="session")
def glucose_design(glucose_case):
    # thesis Sec. 3.6.1: gamma = 1e-4, R = 1, r = 2
    return dobsym.dobc(glucose_case.model, gamma=1e-4, R=1.0, r=2)
