"""LTI disturbed models (2.7)/(2.8)/(5.1) and their linearization from nonlinear CasADi plants.

The disturbed model is

    x'(t) = A x(t) + Bu u(t - h) + Bw w(t),   y = Cy x,   z = Cz x,

with the thesis' names mapped to readable ones: ``Bu`` = B2 (control), ``Bw`` = B1
(disturbance), ``Cy`` = C2 (measured output), ``Cz`` = C1 (controlled output), ``delay`` = h.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from .._validation import as_matrix, as_vector, check_int, check_positive
from ..errors import ArgumentTypeError, ModelError, OptionError

__all__ = ["DisturbedModel", "Linearization", "linearize"]


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=float, copy=True)
    arr.flags.writeable = False
    return arr


class DisturbedModel:
    """LTI disturbed model, eqs. (2.7)/(2.8) and, with an input delay h, (5.1).

    Parameters
    ----------
    A : (n, n) array_like
        State matrix.
    Bu : (n, m) array_like
        Control input matrix (thesis B2). A 1-D vector of length n is read as one input.
    Bw : (n, q) array_like
        Disturbance input matrix (thesis B1). A 1-D vector of length n is one disturbance.
    Cy : (p, n) array_like, optional
        Measured output matrix (thesis C2); identity by default. A 1-D vector is one output.
    Cz : (nz, n) array_like, optional
        Controlled output matrix (thesis C1) weighting z'z in the cost (2.9); identity by default.
    delay : float, optional
        Input delay h >= 0 of (5.1).

    Attributes
    ----------
    n, m, q, p, nz : int
        Numbers of states, control inputs, disturbances, measured and controlled outputs.

    The model is immutable: its matrices are read-only arrays and attributes cannot be set.
    Every violation of the shapes or of finiteness raises :class:`dobsym.ModelError`.

    Examples
    --------
    >>> import dobsym
    >>> G = dobsym.DisturbedModel(A=[[0, 1], [0, 0]], Bu=[0, 1], Bw=[0, 1], Cy=[1, 0])
    >>> G.n, G.m, G.q, G.p
    (2, 1, 1, 1)
    """

    __slots__ = ("A", "Bu", "Bw", "Cy", "Cz", "delay", "n", "m", "q", "p", "nz")

    A: np.ndarray
    Bu: np.ndarray
    Bw: np.ndarray
    Cy: np.ndarray
    Cz: np.ndarray
    delay: float
    n: int
    m: int
    q: int
    p: int
    nz: int

    def __init__(
        self,
        A: Any,
        Bu: Any,
        Bw: Any,
        Cy: Any = None,
        Cz: Any = None,
        delay: float = 0.0,
    ) -> None:
        A_ = as_matrix("A", A)
        if A_.shape[0] != A_.shape[1]:
            raise ModelError(f"A must be square; got shape {A_.shape}")
        n = A_.shape[0]
        if n == 0:
            raise ModelError("A must have at least one state; got shape (0, 0)")
        Bu_ = as_matrix("Bu", Bu, rows=n, rows_label=f"n = {n}")
        Bw_ = as_matrix("Bw", Bw, rows=n, rows_label=f"n = {n}")
        if Bu_.shape[1] == 0:
            raise ModelError(f"Bu must have at least one column (input); got shape {Bu_.shape}")
        if Bw_.shape[1] == 0:
            raise ModelError(
                f"Bw must have at least one column (disturbance); got shape {Bw_.shape}; "
                "use a zero column for an undisturbed model"
            )
        Cy_ = (
            np.eye(n)
            if Cy is None
            else as_matrix("Cy", Cy, cols=n, cols_label=f"n = {n}", vector="row")
        )
        Cz_ = (
            np.eye(n)
            if Cz is None
            else as_matrix("Cz", Cz, cols=n, cols_label=f"n = {n}", vector="row")
        )
        if Cy_.shape[0] == 0:
            raise ModelError(f"Cy must have at least one row (output); got shape {Cy_.shape}")
        if Cz_.shape[0] == 0:
            raise ModelError(f"Cz must have at least one row (output); got shape {Cz_.shape}")
        h = check_positive("delay", delay, allow_zero=True)
        for name, val in (("A", A_), ("Bu", Bu_), ("Bw", Bw_), ("Cy", Cy_), ("Cz", Cz_)):
            object.__setattr__(self, name, _frozen(val))
        object.__setattr__(self, "delay", h)
        object.__setattr__(self, "n", n)
        object.__setattr__(self, "m", Bu_.shape[1])
        object.__setattr__(self, "q", Bw_.shape[1])
        object.__setattr__(self, "p", Cy_.shape[0])
        object.__setattr__(self, "nz", Cz_.shape[0])

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"DisturbedModel is immutable; cannot set {name!r}")

    def __delattr__(self, name: str) -> None:
        raise AttributeError(f"DisturbedModel is immutable; cannot delete {name!r}")

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        # pickled as its constructor call (immutable slots: no state to set after creation)
        return (DisturbedModel, (self.A, self.Bu, self.Bw, self.Cy, self.Cz, self.delay))

    @classmethod
    def from_statespace(cls, sys: Any, **kw: Any) -> DisturbedModel:
        """The model (2.7)/(2.8) of a continuous python-control ``StateSpace``.

        Same as :func:`dobsym.from_statespace`; needs ``dobsym[control]``.

        Parameters
        ----------
        sys : control.StateSpace
            A continuous-time system.
        **kw
            The keywords of :func:`dobsym.from_statespace`: ``control_inputs``,
            ``disturbance_inputs``, ``measured_outputs``, ``performance_outputs``, ``delay``.
        """
        from ._interop import from_statespace

        return from_statespace(sys, **kw)

    def to_statespace(self, **kw: Any) -> Any:
        """This model as a python-control ``StateSpace`` (:func:`dobsym.to_statespace`).

        Parameters
        ----------
        **kw
            The keywords of :func:`dobsym.to_statespace`: ``inputs``, ``outputs``,
            ``states``, ``name``.
        """
        from ._interop import to_statespace

        return to_statespace(self, **kw)

    def replace(self, **changes: Any) -> DisturbedModel:
        """Return a copy with some matrices (or the delay) replaced, validated anew.

        Parameters
        ----------
        **changes
            New values by field name: ``A``, ``Bu``, ``Bw``, ``Cy``, ``Cz``, ``delay``
            (ArgumentTypeError for any other name).
        """
        fields = {k: getattr(self, k) for k in ("A", "Bu", "Bw", "Cy", "Cz", "delay")}
        unknown = set(changes) - set(fields)
        if unknown:
            raise ArgumentTypeError(
                f"unknown DisturbedModel field(s): {', '.join(sorted(unknown))}")
        fields.update(changes)
        return DisturbedModel(**fields)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, DisturbedModel):
            return NotImplemented
        return self.delay == other.delay and all(
            np.array_equal(getattr(self, k), getattr(other, k))
            for k in ("A", "Bu", "Bw", "Cy", "Cz")
        )

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        def mat(name: str) -> str:
            body = np.array2string(getattr(self, name), precision=5, separator=", ",
                                   suppress_small=False, max_line_width=90)
            return f"  {name}=" + body.replace("\n", "\n" + " " * (len(name) + 3))

        head = (
            f"DisturbedModel(n={self.n}, m={self.m}, q={self.q}, p={self.p}, nz={self.nz}, "
            f"delay={self.delay:g}"
        )
        if self.n > 12:
            return head + ")"
        return head + ",\n" + ",\n".join(mat(k) for k in ("A", "Bu", "Bw", "Cy", "Cz")) + ")"


@dataclass(frozen=True)
class Linearization:
    """Result of :func:`linearize`: the disturbed model and the operating point it holds at.

    Attributes
    ----------
    model : DisturbedModel
        The Jacobian model in deviation coordinates (x - x0, u - u0, w - w0).
    x0, u0, w0 : ndarray
        The operating point.
    y0, z0 : ndarray
        The outputs g(x0), h(x0) at the operating point.
    residual : ndarray
        f(x0, u0, w0), the equilibrium residual (zero at an exact equilibrium).
    residual_norm : float
        Its infinity norm.
    """

    model: DisturbedModel
    x0: np.ndarray
    u0: np.ndarray
    w0: np.ndarray
    y0: np.ndarray
    z0: np.ndarray
    residual: np.ndarray
    residual_norm: float


def _as_function(
    name: str, fun: Any, args: Sequence[ca.SX], arg_names: Sequence[str]
) -> ca.Function:
    if isinstance(fun, ca.Function):
        if fun.n_in() != len(args):
            raise ModelError(
                f"{name} must take {len(args)} inputs ({', '.join(arg_names)}); "
                f"the casadi.Function {fun.name()!r} takes {fun.n_in()}"
            )
        for i, a in enumerate(args):
            if fun.size_in(i) != a.shape and fun.numel_in(i) != a.numel():
                raise ModelError(
                    f"the operating point gives {arg_names[i]} {a.numel()} entries but the "
                    f"casadi.Function {name} takes {arg_names[i]} of shape {fun.size_in(i)}"
                )
        return fun
    if callable(fun):
        try:
            out = ca.vec(ca.SX(fun(*args)))
        except Exception as exc:
            raise ArgumentTypeError(
                f"{name} must be a casadi.Function or a callable on CasADi symbols; calling it "
                f"on SX symbols {', '.join(arg_names)} failed ({exc})") from exc
        return ca.Function(name, list(args), [out], list(arg_names), [name])
    raise ModelError(f"{name} must be a casadi.Function or a callable; got {type(fun).__name__}")


def linearize(
    f: Callable[..., Any] | ca.Function,
    x0: Any,
    u0: Any,
    w0: Any = None,
    *,
    g: Callable[..., Any] | ca.Function | None = None,
    h: Callable[..., Any] | ca.Function | None = None,
    nw: int | None = None,
    delay: float = 0.0,
    tol: float = 1e-8,
    allow_non_equilibrium: bool = False,
) -> Linearization:
    """Linearize a nonlinear CasADi plant into an LTI disturbed model (2.7)/(2.8).

    The plant is ``x' = f(x, u, w)``, ``y = g(x)``, ``z = h(x)``; the Jacobians at the operating
    point ``(x0, u0, w0)`` are computed by CasADi's algorithmic differentiation:
    ``A = df/dx``, ``Bu = df/du``, ``Bw = df/dw``, ``Cy = dg/dx``, ``Cz = dh/dx``.

    Parameters
    ----------
    f : casadi.Function or callable
        ``(x, u, w) -> x'``. A Python callable is called once with CasADi SX symbols.
    x0, u0 : array_like
        Operating point of the state and input.
    w0 : array_like, optional
        Operating disturbance (zeros by default; then ``nw`` or a casadi.Function gives its size).
    g, h : casadi.Function or callable, optional
        Measured and controlled outputs ``x -> y``, ``x -> z``; the identity by default.
    nw : int, optional
        Number of disturbances when ``w0`` is not given and ``f`` is a plain callable.
    delay : float
        Input delay h of the resulting model (5.1).
    tol : float
        Tolerance on the infinity norm of ``f(x0, u0, w0)`` for the point to count as an
        equilibrium.
    allow_non_equilibrium : bool
        Linearize anyway at a point that is not an equilibrium (the residual is reported).

    Returns
    -------
    Linearization
        ``.model`` (the :class:`DisturbedModel`), the operating point and ``.residual``.

    Raises
    ------
    ModelError
        Bad shapes, or ``||f(x0, u0, w0)||_inf > tol`` without ``allow_non_equilibrium``.

    See Also
    --------
    DisturbedModel : The LTI disturbed model the linearization returns.
    NonlinearPlant : The nonlinear plant to simulate against the linear design.
    from_statespace : A disturbed model from a python-control StateSpace.
    """
    x0v = as_vector("x0", x0)
    u0v = as_vector("u0", u0)
    tol = check_positive("tol", tol, error=OptionError)
    if w0 is None:
        if isinstance(f, ca.Function) and f.n_in() == 3:
            nw_ = f.numel_in(2)
        elif nw is not None:
            nw_ = check_int("nw", nw, minimum=0, error=OptionError)
        else:
            raise ModelError("give w0 (or nw) to fix the number of disturbances of f(x, u, w)")
        w0v = np.zeros(nw_)
    else:
        w0v = as_vector("w0", w0)
    n, m, q = x0v.size, u0v.size, w0v.size
    x = ca.SX.sym("x", n)
    u = ca.SX.sym("u", m)
    w = ca.SX.sym("w", q)
    F = _as_function("f", f, [x, u, w], ["x", "u", "w"])
    fx = ca.vec(F(x, u, w))
    if fx.numel() != n:
        raise ModelError(f"f must return {n} entries (the size of x0); got {fx.numel()}")
    G = _as_function("g", g if g is not None else (lambda s: s), [x], ["x"])
    H = _as_function("h", h if h is not None else (lambda s: s), [x], ["x"])
    gx, hx = ca.vec(G(x)), ca.vec(H(x))
    jac = ca.Function(
        "jacobians",
        [x, u, w],
        [fx, ca.jacobian(fx, x), ca.jacobian(fx, u), ca.jacobian(fx, w), gx, hx,
         ca.jacobian(gx, x), ca.jacobian(hx, x)],
    )
    res, A, Bu, Bw, y0, z0, Cy, Cz = (np.array(v, dtype=float) for v in jac(x0v, u0v, w0v))
    res = res.reshape(-1)
    rnorm = float(np.max(np.abs(res))) if res.size else 0.0
    if not np.isfinite(rnorm):
        raise ModelError("f(x0, u0, w0) is not finite at the operating point")
    if rnorm > tol and not allow_non_equilibrium:
        worst = int(np.argmax(np.abs(res)))
        raise ModelError(
            f"the operating point is not an equilibrium: ||f(x0, u0, w0)||_inf = {rnorm:.3e} "
            f"> tol = {tol:.1e} (largest in state {worst}); pass allow_non_equilibrium=True "
            "to linearize anyway"
        )
    model = DisturbedModel(A, Bu, Bw, Cy, Cz, delay=delay)
    return Linearization(
        model=model,
        x0=_frozen(x0v),
        u0=_frozen(u0v),
        w0=_frozen(w0v),
        y0=_frozen(y0.reshape(-1)),
        z0=_frozen(z0.reshape(-1)),
        residual=_frozen(res),
        residual_norm=rnorm,
    )
