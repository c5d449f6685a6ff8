"""Sensor and process noise for :func:`dobsym.simulate` (the model layer of dobsym).

A noise model gives one sample per sampling instant of a run; :func:`dobsym.simulate`
draws the samples of the whole grid in numpy before the run and feeds them to the compiled
loop as a per-step input, so a run is reproducible bit for bit from its seeds.

* :class:`White`: independent normal samples N(0, std^2);
* :class:`AR1`: the stationary first-order autoregression v_k = corr v_{k-1} + e_k, started
  in its stationary law: ``std`` is the marginal standard deviation, ``corr`` the lag-1
  correlation;
* :class:`Sequence`: user-given samples, shape (N, p) (or (N,) for one signal), at least one
  per instant of the run;
* :class:`Quantized`: the measurement rounded to the nearest multiple of ``step`` (in the
  model coordinates of y, after the optional ``inner`` noise); measurements only.

``simulate(..., noise=...)`` takes one model for all measured outputs (independent samples
per output, from one generator) or a sequence of one model per output; ``process_noise=``
the same for the plant's exogenous inputs d (added to d and held over each period).
Seeds go to ``numpy.random.default_rng(seed)``; ``seed=None`` draws fresh entropy.
"""

from __future__ import annotations

from collections.abc import Mapping
from collections.abc import Sequence as _Seq
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.signal import lfilter

from ._validation import check_finite, check_positive
from .errors import ArgumentTypeError, ModelError
from .model import NonlinearPlant

__all__ = ["AR1", "NoiseModel", "Quantized", "Sequence", "White", "draw", "loop_inputs", "quantize"]


def _seed(seed: object) -> int | None:
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ModelError(f"noise seed must be a non-negative integer or None; got {seed!r}")
    return int(seed)


class NoiseModel:
    """Base class: ``samples(n, p)`` returns an (n, p) array; ``step`` the quantization."""

    step: float | None = None

    def samples(self, n: int, p: int) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


@dataclass(frozen=True)
class White(NoiseModel):
    """White Gaussian noise N(0, std^2), independent over time and outputs."""

    std: float
    seed: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "std", check_positive("noise std", self.std, allow_zero=True))
        object.__setattr__(self, "seed", _seed(self.seed))

    def samples(self, n: int, p: int) -> np.ndarray:
        return self.std * np.random.default_rng(self.seed).standard_normal((n, p))


@dataclass(frozen=True)
class AR1(NoiseModel):
    """Stationary AR(1) noise: marginal std ``std``, lag-1 correlation ``corr`` in (-1, 1)."""

    std: float
    corr: float
    seed: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "std", check_positive("noise std", self.std, allow_zero=True))
        c = check_finite("noise corr", self.corr)
        if not -1.0 < c < 1.0:
            raise ModelError(f"noise corr must be in (-1, 1); got {self.corr!r}")
        object.__setattr__(self, "corr", c)
        object.__setattr__(self, "seed", _seed(self.seed))

    def samples(self, n: int, p: int) -> np.ndarray:
        e = np.random.default_rng(self.seed).standard_normal((n, p))
        v = np.empty((n, p))
        c, s = self.corr, self.std
        v[0] = s * e[0]  # the stationary law
        innov = s * np.sqrt(1.0 - c * c)
        if n > 1:  # v_k = c v_(k-1) + innov e_k, as one filter (a Python loop held the GIL)
            v[1:] = lfilter([innov], [1.0, -c], e[1:], axis=0, zi=(c * v[0])[None, :])[0]
        return v


class Sequence(NoiseModel):
    """User-given noise samples: (N, p), or (N,) for one signal; N must cover the run."""

    def __init__(self, samples: ArrayLike) -> None:
        try:
            a = np.array(samples, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ModelError(f"noise Sequence samples must be a real array; got "
                             f"{type(samples).__name__}") from exc
        if a.ndim == 1:
            a = a[:, None]
        if a.ndim != 2 or a.shape[0] == 0 or not np.all(np.isfinite(a)):
            raise ModelError(f"noise Sequence samples must be a finite (N, p) or (N,) array; "
                             f"got shape {np.shape(samples)}")
        a.flags.writeable = False
        self.values = a

    def samples(self, n: int, p: int) -> np.ndarray:
        N, cols = self.values.shape
        if N < n:
            raise ModelError(f"noise Sequence has {N} samples; the run needs {n} (one per "
                             f"instant of the grid)")
        if cols != p:
            raise ModelError(f"noise Sequence must have {p} columns; got {cols}")
        return self.values[:n]

    def __repr__(self) -> str:
        return f"Sequence(<{self.values.shape[0]} x {self.values.shape[1]}>)"


@dataclass(frozen=True)
class Quantized(NoiseModel):
    """Quantization of the measurement to multiples of ``step`` (after ``inner`` noise)."""

    step: float
    inner: NoiseModel | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "step", check_positive("noise step", self.step))
        if self.inner is not None and (not isinstance(self.inner, NoiseModel)
                                       or isinstance(self.inner, Quantized)):
            raise ArgumentTypeError(f"noise Quantized inner must be White, AR1, Sequence or "
                                    f"None; got {self.inner!r:.60}")

    def samples(self, n: int, p: int) -> np.ndarray:
        return np.zeros((n, p)) if self.inner is None else self.inner.samples(n, p)


def draw(name: str, spec: object, p: int, n: int, *,
         quantize: bool = True) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The samples (n, p) of ``spec`` (one model, or one per signal) and the quantization
    steps (p,) (0: none; None when no signal is quantized); (None, None) for ``spec=None``.
    Errors name ``name`` (``noise`` or ``process_noise``)."""
    if spec is None:
        return None, None
    if isinstance(spec, NoiseModel):
        models: list[NoiseModel] = [spec]
    elif isinstance(spec, _Seq) and not isinstance(spec, str):
        models = list(spec)
        if len(models) != p or not all(isinstance(mdl, NoiseModel) for mdl in models):
            raise ModelError(f"{name} must be one noise model or a sequence of {p} (one per "
                             f"signal); got {spec!r:.80}")
    else:
        raise ArgumentTypeError(f"{name} must be a dobsym.noise model (White, AR1, Sequence, "
                                f"Quantized) or a sequence of them; got {type(spec).__name__}")
    if p == 0:
        raise ModelError(f"{name}: the plant has no signal to add it to")
    try:
        if len(models) == 1:
            v = np.array(models[0].samples(n, p), dtype=float)
            steps = np.full(p, models[0].step or 0.0)
        else:
            v = np.hstack([np.array(mdl.samples(n, 1), dtype=float) for mdl in models])
            steps = np.array([mdl.step or 0.0 for mdl in models])
    except ModelError as exc:
        raise ModelError(f"{name}: {exc}") from None
    if np.any(steps > 0) and not quantize:
        raise ModelError(f"{name} cannot be Quantized (quantization is for measurements)")
    return np.ascontiguousarray(v), (steps if np.any(steps > 0) else None)


def loop_inputs(plant: NonlinearPlant, p: int, n: int, noise: object, process_noise: object,
                params: Mapping[str, float] | None,
                ) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
    """The optional inputs of the simulation loop for ``n`` instants: ``v_k`` (measurement
    noise, ``p`` outputs), ``w_k`` (process noise on d), ``p`` (the parameter vector with the
    overrides ``params``), each present only when used; and the quantization steps."""
    inputs: dict[str, np.ndarray] = {}
    v, steps = draw("noise", noise, p, n)
    w, _ = draw("process_noise", process_noise, plant.nd, n, quantize=False)
    for name, a in (("v_k", v), ("w_k", w)):
        if a is not None:
            inputs[name] = a
    pvec = plant.param_vector(params)  # refuses unknown names
    if pvec.size:
        inputs["p"] = pvec
    return inputs, steps


def quantize(y: np.ndarray, steps: np.ndarray | None) -> np.ndarray:
    """``y`` rounded to the multiples of ``steps`` (entries with step 0 unchanged), as the
    compiled loop does: ``step * floor(y / step + 1/2)``."""
    if steps is None:
        return y
    q = np.where(steps > 0, steps, 1.0)
    return np.where(steps > 0, q * np.floor(y / q + 0.5), y)
