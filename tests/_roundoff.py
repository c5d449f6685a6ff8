"""The round-off harness of the ``numerics`` tests.

A verdict that a 1-ulp change can flip is a bug in the verdict: the Python side of dobsym runs
numpy's BLAS, whose summation order (and so the last bits of every product) differs between
CPUs and OpenBLAS kernels. Instead of changing the machine's BLAS settings (never done here),
``pytest -m numerics --roundoff SEED`` re-runs every numerically sensitive test with the
matrices of every :class:`dobsym.DisturbedModel` perturbed by seeded relative round-off
(``perturb``: a * (1 + 1e-14 N(0, 1)), about 45 ulp, the size of the differences seen between
kernels). The perturbation is a function of the matrix's bytes and the seed, so two models
built from the same data stay bit-identical (comparisons of two code paths on the same model
keep their meaning), and a matrix is perturbed once (a model built from a perturbed model's
matrices, e.g. ``model.replace(delay=...)``, keeps them). Tests that drive a subprocess (the
CLI) are not perturbed.
"""

from __future__ import annotations

import zlib

import numpy as np

import dobsym

#: relative size of the perturbation (about 45 ulp in double precision)
ROUNDOFF = 1e-14

_MATRICES = ("A", "Bu", "Bw", "Cy", "Cz")


def _digest(a: np.ndarray) -> int:
    return zlib.crc32(np.ascontiguousarray(a, dtype=float).tobytes()) ^ hash(a.shape)


def perturb(a: np.ndarray, seed: int, rel: float = ROUNDOFF) -> np.ndarray:
    """``a * (1 + rel N(0, 1))`` entrywise, drawn from ``seed`` and the bytes of ``a`` (exact
    zeros stay zero: a structural zero of a model is not round-off)."""
    a = np.asarray(a, dtype=float)
    rng = np.random.default_rng([seed, zlib.crc32(np.ascontiguousarray(a).tobytes())])
    return a * (1.0 + rel * rng.standard_normal(a.shape))


def perturbed_model(model: dobsym.DisturbedModel, seed: int,
                    rel: float = ROUNDOFF) -> dobsym.DisturbedModel:
    """The same model with every matrix perturbed by :func:`perturb`."""
    return dobsym.DisturbedModel(*(perturb(getattr(model, k), seed, rel) for k in _MATRICES),
                                 delay=model.delay)


def install(seed: int) -> None:
    """Perturb the matrices of every DisturbedModel built from now on in this process."""
    cls = dobsym.DisturbedModel
    if getattr(cls, "_roundoff_seed", None) is not None:
        return
    original = cls.__init__
    done: set[int] = set()  # digests of matrices this harness produced: never perturbed twice

    def __init__(self, *args, **kw):  # type: ignore[no-untyped-def]
        original(self, *args, **kw)
        for k in _MATRICES:
            a = getattr(self, k)
            if _digest(a) in done:  # already perturbed (model.replace(...), a copy)
                continue
            a = perturb(a, seed)
            a.flags.writeable = False
            done.add(_digest(a))
            object.__setattr__(self, k, a)

    cls.__init__ = __init__  # type: ignore[method-assign]
    type.__setattr__(cls, "_roundoff_seed", seed)


def active_seed() -> int | None:
    """The seed of the installed harness, or None for an unperturbed run."""
    return getattr(dobsym.DisturbedModel, "_roundoff_seed", None)
