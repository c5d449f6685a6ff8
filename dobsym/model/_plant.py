"""The nonlinear plant that a controller is simulated against (the model layer of dobsym).

A :class:`NonlinearPlant` bundles what :func:`dobsym.simulate` needs of the real plant:

* ``rhs``: the CasADi Function ``(x, u, d) -> x'`` (or ``(x, u) -> x'``) in the plant's own,
  absolute coordinates, where ``d`` are the known exogenous inputs of a scenario (rail
  velocity, meal glucose appearance, ...) that the controller does not see;
* the operating point ``x_op``, ``u_op`` at which the design model (2.8) was obtained (the
  controller works in deviations from it: the plant receives ``u_op + u``);
* ``measure``: ``x -> y`` and ``output``: ``x -> z`` in the design model's (deviation)
  coordinates — the measurement fed to the controller and the controlled output of the
  cost (2.9); when omitted, ``Cy (x - x_op)`` and ``Cz (x - x_op)`` of the controller's design
  model (which then needs as many states as the plant);
* optionally ``delay`` (the plant's input delay h; default: the design model's),
  ``state_names`` (for messages) and ``params``: named plant parameters.

Parametric plants: with ``params`` (a mapping name -> nominal value) the right-hand side takes
the parameter vector as its *last* input, ``p = [params[name] for name in params]`` in the
mapping's order: ``rhs: (x, u, d, p) -> x'`` or ``(x, u, p) -> x'``. The simulator compiles
the loop once with ``p`` symbolic and feeds its value at run time
(``simulate(..., params={name: value})`` overrides the nominal values), so one compiled loop
serves every parameter set. ``measure`` and ``output`` do not depend on ``p``.

Every thesis case study (:class:`dobsym.examples.CaseStudy`) is a NonlinearPlant.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import casadi as ca
import numpy as np

from .._validation import as_vector, check_finite, check_instance
from ..errors import ArgumentTypeError, ModelError
from ._lti import DisturbedModel

__all__ = ["NonlinearPlant", "symbolic_map"]


def symbolic_map(name: str, fun: object, nx: int) -> ca.Function:
    """``fun`` (a casadi.Function or a callable on CasADi symbols) as the SX Function
    ``name: x[nx] -> y`` with a column-vector output."""
    x = ca.SX.sym("x", nx)
    try:
        out: Any = fun(x)  # type: ignore[operator]
    except Exception as exc:
        raise ArgumentTypeError(
            f"{name} must be a casadi.Function or a callable on CasADi symbols; calling it on a "
            f"CasADi SX of {nx} states failed ({exc})"
        ) from exc
    if isinstance(out, dict):
        out = next(iter(out.values()))
    out = ca.SX(out) if not isinstance(out, ca.SX) else out
    return ca.Function(name, [x], [ca.vec(out)], ["x"], ["y" if name == "measure" else "z"])


@dataclass(frozen=True, eq=False)
class NonlinearPlant:
    """A nonlinear plant for closed-loop simulation (see the module docstring).

    Parameters
    ----------
    rhs : casadi.Function
        ``(x, u, d) -> x'`` or ``(x, u) -> x'``, absolute coordinates.
    x_op, u_op : array_like
        Operating point (default zero).
    measure, output : casadi.Function or callable, optional
        ``x -> y`` and ``x -> z`` in model (deviation) coordinates; stored as SX Functions.
    delay : float, optional
        Input delay h >= 0 of the plant; None: the controller's design model's ``delay``.
    state_names : sequence of str, optional
        One name per state (default ``x[0]``, ``x[1]``, ...).
    params : mapping of str to float, optional
        Named plant parameters and their nominal values; ``rhs`` then takes ``p`` (one entry
        per name, in this order) as its last input.

    Examples
    --------
    >>> import casadi as ca
    >>> import dobsym
    >>> x, u = ca.SX.sym("x"), ca.SX.sym("u")
    >>> tank = dobsym.NonlinearPlant(ca.Function("f", [x, u], [-ca.sqrt(x) + u]), x_op=[4.0],
    ...                              u_op=[2.0])
    >>> tank.nx, tank.m, tank.nd
    (1, 1, 0)
    >>> a = ca.SX.sym("p", 1)  # the outflow coefficient as a parameter: rhs (x, u, p)
    >>> tank_a = dobsym.NonlinearPlant(ca.Function("f", [x, u, a], [-a * ca.sqrt(x) + u]),
    ...                                x_op=[4.0], u_op=[2.0], params={"a": 1.0})
    >>> tank_a.nd, list(tank_a.params), tank_a.param_vector({"a": 0.5})
    (0, ['a'], array([0.5]))
    """

    rhs: ca.Function
    x_op: np.ndarray = None  # type: ignore[assignment]  # None: zero (set in __post_init__)
    u_op: np.ndarray = None  # type: ignore[assignment]
    measure: ca.Function | Callable[[Any], Any] | None = None
    output: ca.Function | Callable[[Any], Any] | None = None
    delay: float | None = None
    state_names: tuple[str, ...] | None = None
    params: Mapping[str, float] | None = None

    @classmethod
    def from_model(cls, model: DisturbedModel, *, name: str = "design_model") -> NonlinearPlant:
        """The disturbed model (2.7)/(2.8) itself as the plant to simulate.

        ``x' = A x + Bu u(t - h) + Bw d``, ``y = Cy x``, ``z = Cz x`` with the model's input
        delay ``h``, in deviation coordinates (operating point zero), ``d`` the disturbance:
        the "design model" of a verification, e.g. ``simulate(NonlinearPlant.from_model(
        model), ctrl, exogenous=w)`` when no nonlinear plant is given.

        Parameters
        ----------
        model : DisturbedModel
            The model whose matrices (and input delay) define the plant.
        name : str
            The name of the right-hand side ``casadi.Function`` (default ``"design_model"``).

        Examples
        --------
        >>> import dobsym
        >>> G = dobsym.DisturbedModel([[0, 1], [0, 0]], [0, 1], [[0], [1]], [1, 0])
        >>> plant = NonlinearPlant.from_model(G)
        >>> plant.nx, plant.m, plant.nd, float(plant.rhs([1, 2], [3], [4])[1])
        (2, 1, 1, 7.0)
        """
        check_instance("model", model, DisturbedModel)
        x, u, d = (ca.SX.sym("x", model.n), ca.SX.sym("u", model.m),
                   ca.SX.sym("d", model.q))
        rhs = ca.mtimes(ca.DM(model.A), x) + ca.mtimes(ca.DM(model.Bu), u) \
            + ca.mtimes(ca.DM(model.Bw), d)
        return cls(ca.Function(name, [x, u, d], [rhs], ["x", "u", "d"], ["xdot"]),
                   measure=ca.Function("y", [x], [ca.mtimes(ca.DM(model.Cy), x)]),
                   output=ca.Function("z", [x], [ca.mtimes(ca.DM(model.Cz), x)]),
                   delay=float(model.delay) if model.delay else None)

    @classmethod
    def from_nlsys(cls, sys: Any, **kw: Any) -> NonlinearPlant:
        """A continuous python-control ``NonlinearIOSystem`` as a plant.

        Same as :func:`dobsym.plant_from_nlsys`: the update function is traced once on
        CasADi symbols; needs ``dobsym[control]``.

        Parameters
        ----------
        sys : control.NonlinearIOSystem
            A continuous-time system.
        **kw
            The keywords of :func:`dobsym.plant_from_nlsys`: ``x_op``, ``u_op``,
            ``control_inputs``, ``exogenous_inputs``, ``measured_outputs``,
            ``performance_outputs``, ``delay``.
        """
        from ._interop import plant_from_nlsys

        return plant_from_nlsys(sys, **kw)

    def _parametric(self) -> bool:
        """Whether ``rhs`` takes the parameter vector ``p`` (its last input)."""
        return self.params is not None

    def __getstate__(self) -> dict[str, Any]:
        # pickle (Dask process workers): the read-only params as a dict (a mappingproxy does
        # not pickle), re-wrapped by __setstate__; the CasADi Functions pickle themselves
        state = dict(self.__dict__)
        if isinstance(state.get("params"), Mapping):
            state["params"] = dict(state["params"])
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        state = dict(state)
        if isinstance(state.get("params"), Mapping):
            state["params"] = MappingProxyType(dict(state["params"]))
        for value in state.values():
            if isinstance(value, np.ndarray):  # the operating point stays read-only
                value.flags.writeable = False
        self.__dict__.update(state)

    def __post_init__(self) -> None:
        f = self.rhs
        if not isinstance(f, ca.Function):
            raise ArgumentTypeError(f"rhs must be a casadi.Function (x, u[, d]) -> xdot; got "
                                    f"{type(f).__name__}")
        npar = _check_params(self) if self._parametric() else 0
        if f.n_in() - int(self._parametric()) not in (2, 3) or f.n_out() < 1:
            want = ("(x, u[, d], p) (p: the params)" if self._parametric()
                    else "(x, u[, d])")
            raise ModelError(f"rhs must have inputs {want} and output xdot; got "
                             f"{f.n_in()} inputs and {f.n_out()} outputs")
        if self._parametric() and f.numel_in(f.n_in() - 1) != npar:
            raise ModelError(f"params: rhs's last input p must have {npar} entries (one per "
                             f"parameter); got {f.numel_in(f.n_in() - 1)}")
        nx, m = f.numel_in(0), f.numel_in(1)
        if f.numel_out(0) != nx:
            raise ModelError(f"rhs: its output xdot must have {nx} entries (nx = {nx}); got "
                             f"{f.numel_out(0)}")
        x_op = np.zeros(nx) if self.x_op is None else as_vector("x_op", self.x_op, size=nx)
        u_op = np.zeros(m) if self.u_op is None else as_vector("u_op", self.u_op, size=m)
        for a in (x_op, u_op):
            a.flags.writeable = False
        set_ = object.__setattr__
        set_(self, "x_op", x_op)
        set_(self, "u_op", u_op)
        for name in ("measure", "output"):
            fun = getattr(self, name)
            if fun is not None:
                set_(self, name, symbolic_map(name, fun, nx))
        if self.delay is not None:
            try:
                h = float(self.delay)
            except (TypeError, ValueError):
                raise ModelError(f"delay must be a real number >= 0; got {self.delay!r}") from None
            if not np.isfinite(h) or h < 0:
                raise ModelError(f"delay must be finite and >= 0; got {self.delay!r}")
            set_(self, "delay", h)
        if self.state_names is not None:
            names = tuple(self.state_names)
            if len(names) != nx:
                raise ModelError(f"state_names must have {nx} entries; got {len(names)}")
            if not all(isinstance(s, str) for s in names):
                raise ModelError(f"state_names must be strings; got {names!r}")
            set_(self, "state_names", names)

    @property
    def nx(self) -> int:
        """Number of plant states."""
        return int(self.rhs.numel_in(0))

    @property
    def m(self) -> int:
        """Number of inputs."""
        return int(self.rhs.numel_in(1))

    @property
    def nd(self) -> int:
        """Number of exogenous inputs d (0 for ``(x, u) -> x'``)."""
        return int(self.rhs.numel_in(2)) if self.rhs.n_in() - self._parametric() == 3 else 0

    @property
    def param_values(self) -> np.ndarray:
        """The nominal parameter vector p (empty for a plant without parameters)."""
        if not self._parametric() or self.params is None:
            return np.zeros(0)
        return np.array([float(v) for v in self.params.values()])

    def param_vector(self, overrides: Mapping[str, float] | None) -> np.ndarray:
        """p with ``overrides`` (name -> value) replacing nominal values; unknown names are
        refused naming them.

        Parameters
        ----------
        overrides : mapping of str to float, or None
            Parameter values by name (finite); None: the nominal vector.

        Returns
        -------
        ndarray (number of parameters,)
            In the order of ``params``.
        """
        p = self.param_values
        if overrides is None:
            return p
        if not isinstance(overrides, Mapping):
            raise ArgumentTypeError(f"params must be a mapping name -> value; got "
                                    f"{type(overrides).__name__}")
        names = list(self.params or {}) if self._parametric() else []
        unknown = sorted(str(k) for k in overrides if k not in names)
        if unknown:
            known = ", ".join(names) if names else "none: the plant has no parameters"
            raise ModelError(f"params: unknown plant parameter(s) {', '.join(unknown)} "
                             f"(known: {known})")
        for k, v in overrides.items():
            p[names.index(k)] = check_finite(f"params[{k!r}]", v)
        return p

    def with_(self, **changes: Any) -> NonlinearPlant:
        """A plain :class:`NonlinearPlant` with some fields replaced (validated anew).

        Parameters
        ----------
        **changes
            New values by field name: ``rhs``, ``x_op``, ``u_op``, ``measure``, ``output``,
            ``delay``, ``state_names``, ``params`` (ArgumentTypeError for any other name; a
            value of None keeps the field as it is).
        """
        fields = {k: getattr(self, k) for k in ("rhs", "x_op", "u_op", "measure", "output",
                                                 "delay", "state_names", "params")}
        if not self._parametric():
            fields["params"] = None
        unknown = set(changes) - set(fields)
        if unknown:
            raise ArgumentTypeError(f"unknown NonlinearPlant field(s): "
                                    f"{', '.join(sorted(unknown))}")
        fields.update({k: v for k, v in changes.items() if v is not None})
        return NonlinearPlant(**fields)


def _check_params(plant: NonlinearPlant) -> int:
    """Validate ``plant.params`` (names -> finite nominal values), store it read-only and
    return the number of parameters."""
    params = plant.params
    if not isinstance(params, Mapping):
        raise ArgumentTypeError(f"params must be a mapping name -> nominal value; got "
                                f"{type(params).__name__}")
    clean: dict[str, float] = {}
    for k, v in params.items():
        if not isinstance(k, str):
            raise ModelError(f"params: names must be strings; got {k!r}")
        clean[k] = check_finite(f"params[{k!r}]", v)
    object.__setattr__(plant, "params", MappingProxyType(clean))
    return len(clean)


def as_plant(plant: object) -> NonlinearPlant:
    """``plant`` as a NonlinearPlant (a bare casadi.Function gets the zero operating point)."""
    if isinstance(plant, ca.Function):
        return NonlinearPlant(plant)
    return check_instance("plant", plant, NonlinearPlant,
                          what="casadi.Function (x, u, d) -> xdot or a NonlinearPlant")
