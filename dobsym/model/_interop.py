"""python-control interop of the model layer: state-space models and nonlinear plants.

* :func:`from_statespace` reads a continuous ``control.StateSpace`` as the disturbed model
  (2.7)/(2.8): its inputs split into control inputs u (``Bu``, thesis B2) and disturbances w
  (``Bw``, B1), its outputs into measured outputs y (``Cy``, C2) and controlled outputs z
  (``Cz``, C1);
* :func:`to_statespace` is the inverse: ``x' = A x + [Bu Bw] [u; d]``, ``[y; z] = [Cy; Cz] x``
  with named signals ``u[i]``, ``d[i]``, ``y[i]``, ``z[i]``;
* :func:`plant_from_nlsys` turns a continuous ``control.NonlinearIOSystem`` into the
  :class:`~dobsym.NonlinearPlant` that :func:`dobsym.simulate` integrates, by evaluating its
  ``updfcn`` (and ``outfcn``) once on CasADi symbols.

python-control is an optional dependency (``pip install 'dobsym[control]'``); it is imported
when one of these functions is called, never when dobsym is.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from .._validation import as_vector, check_positive
from ..errors import ArgumentTypeError, DobsymError, ModelError
from ._lti import DisturbedModel
from ._plant import NonlinearPlant

__all__ = ["from_statespace", "plant_from_nlsys", "python_control", "to_statespace"]

Selection = int | str | Sequence[int | str]


def python_control() -> Any:
    """The ``control`` module, or a :class:`DobsymError` that says how to install it."""
    try:
        import control
    except ImportError as exc:
        raise DobsymError(
            "this needs python-control, dobsym's optional [control] extra: "
            "pip install 'dobsym[control]'") from exc
    return control


def _select(name: str, spec: object, labels: Sequence[str], find: Any, what: str, *,
            allow_empty: bool = False) -> list[int]:
    """Indices of ``spec`` (an index, a signal name or a sequence of them; a name may be a
    python-control base name such as ``"u"`` for ``u[0], u[1], ...``) among ``labels``."""
    items: Sequence[object]
    if spec is None:
        items = []
    elif isinstance(spec, str | int | np.integer):
        items = [spec]
    elif isinstance(spec, Sequence):
        items = list(spec)
    else:
        raise ArgumentTypeError(f"{name} must be an index, a signal name or a sequence of them; "
                                f"got {type(spec).__name__}")
    out: list[int] = []
    for item in items:
        if isinstance(item, str):
            found = find(item)
            if found is None:
                raise ModelError(f"{name}: sys has no {what} named {item!r} (its {what}s: "
                                 f"{', '.join(labels)})")
            out.extend(int(i) for i in found)
        elif isinstance(item, int | np.integer) and not isinstance(item, bool):
            if not 0 <= item < len(labels):
                raise ModelError(f"{name}: {what} index {item} is out of range 0..{len(labels) - 1}"
                                 f" (sys has {len(labels)} {what}s)")
            out.append(int(item))
        else:
            raise ArgumentTypeError(f"{name} must hold {what} indices or names; got {item!r}")
    if len(set(out)) != len(out):
        dup = sorted({labels[i] for i in out if out.count(i) > 1})
        raise ModelError(f"{name} selects the {what}(s) {', '.join(dup)} more than once")
    if not out and not allow_empty:
        raise ModelError(f"{name} must select at least one {what} of sys")
    return out


def _continuous(name: str, sys: Any, kind: str) -> None:
    """ModelError naming ``name`` unless ``sys`` is continuous-time (dt = 0, or unspecified)."""
    if sys.dt is not None and not (sys.dt is not True and sys.dt == 0):
        raise ModelError(f"{name} is a discrete-time {kind} (dt = {sys.dt}); the disturbed "
                         "model (2.7) and the plant dobsym simulates are continuous-time: use "
                         "the continuous system (control.d2c undoes a ZOH sampling)")


def from_statespace(
    sys: Any,
    *,
    control_inputs: Selection,
    disturbance_inputs: Selection,
    measured_outputs: Selection,
    performance_outputs: Selection | None = None,
    delay: float = 0.0,
) -> DisturbedModel:
    """The disturbed model (2.7)/(2.8) of a continuous python-control ``StateSpace``.

    ``A`` is ``sys.A``; ``Bu`` and ``Bw`` are the columns of ``sys.B`` of the control and the
    disturbance inputs; ``Cy`` and ``Cz`` the rows of ``sys.C`` of the measured and the
    performance (controlled) outputs. Inputs selected by neither are dropped (held at zero).

    Parameters
    ----------
    sys : control.StateSpace
        Continuous-time (``dt = 0``; an unspecified timebase ``dt = None`` is read as
        continuous).
    control_inputs, disturbance_inputs : int, str or sequence of them
        Inputs of ``sys`` by index or name (a python-control base name such as ``"u"``
        selects ``u[0], u[1], ...``); the two must not overlap.
    measured_outputs : int, str or sequence of them
        Outputs measured by the controller (``Cy``).
    performance_outputs : int, str or sequence of them, optional
        Outputs weighted by the cost (2.9) (``Cz``); may repeat measured ones. Default: the
        model's default ``Cz = I`` (every state).
    delay : float
        Input delay h of (5.1).

    Returns
    -------
    DisturbedModel

    Raises
    ------
    ModelError
        A discrete-time ``sys``, an index out of range or an unknown name (naming the
        argument), overlapping control and disturbance inputs, a feedthrough ``D`` from a
        selected input to a selected output (the model (2.7) has none).
    ArgumentTypeError
        ``sys`` not a ``control.StateSpace``.
    DobsymError
        python-control is not installed.

    Examples
    --------
    >>> import control
    >>> import dobsym
    >>> sys = control.ss([[0, 1], [0, -1]], [[0, 0], [1, 1]], [[1, 0], [0, 1]], 0,
    ...                  inputs=["V", "load"], outputs=["angle", "speed"])
    >>> G = dobsym.from_statespace(sys, control_inputs="V", disturbance_inputs="load",
    ...                            measured_outputs="angle", performance_outputs=["angle"])
    >>> G.Bu.ravel(), G.Bw.ravel(), G.Cy
    (array([0., 1.]), array([0., 1.]), array([[1., 0.]]))

    See Also
    --------
    to_statespace : The inverse: a disturbed model as a StateSpace.
    DisturbedModel : The model (2.7)/(2.8) that is built.
    plant_from_nlsys : A python-control NonlinearIOSystem as a dobsym plant.
    """
    ct = python_control()
    if not isinstance(sys, ct.StateSpace):
        raise ArgumentTypeError(f"sys must be a control.StateSpace (convert a transfer function "
                                f"with control.ss(sys)); got {type(sys).__name__}")
    _continuous("sys", sys, "StateSpace")
    ins, outs = list(sys.input_labels), list(sys.output_labels)
    iu = _select("control_inputs", control_inputs, ins, sys.find_inputs, "input")
    iw = _select("disturbance_inputs", disturbance_inputs, ins, sys.find_inputs, "input")
    both = sorted(set(iu) & set(iw))
    if both:
        raise ModelError(f"control_inputs and disturbance_inputs overlap in "
                         f"{', '.join(ins[i] for i in both)}: an input is one or the other")
    iy = _select("measured_outputs", measured_outputs, outs, sys.find_outputs, "output")
    iz = (None if performance_outputs is None else
          _select("performance_outputs", performance_outputs, outs, sys.find_outputs, "output"))
    A, B, C, D = (np.asarray(M, dtype=float) for M in (sys.A, sys.B, sys.C, sys.D))
    rows = iy + (iz or [])
    Dsel = D[np.ix_(rows, iu + iw)]
    if np.any(Dsel != 0):
        r, c = np.argwhere(Dsel != 0)[0]
        raise ModelError(f"sys has a feedthrough D from input {ins[(iu + iw)[c]]} to output "
                         f"{outs[rows[r]]} (D = {Dsel[r, c]:g}); the disturbed model (2.7) has "
                         "y = Cy x, z = Cz x without one")
    return DisturbedModel(A, B[:, iu], B[:, iw], C[iy], None if iz is None else C[iz],
                          delay=check_positive("delay", delay, allow_zero=True))


def _names(name: str, given: Sequence[str] | None, default: list[str]) -> list[str]:
    if given is None:
        return default
    if isinstance(given, str) or not all(isinstance(s, str) for s in given):
        raise ArgumentTypeError(f"{name} must be a sequence of {len(default)} signal names")
    out = list(given)
    if len(out) != len(default):
        raise ModelError(f"{name} must have {len(default)} names; got {len(out)}")
    return out


def to_statespace(
    model: DisturbedModel,
    *,
    inputs: Sequence[str] | None = None,
    outputs: Sequence[str] | None = None,
    states: Sequence[str] | None = None,
    name: str | None = None,
) -> Any:
    """The disturbed model (2.7)/(2.8) as a continuous python-control ``StateSpace``.

    ``x' = A x + [Bu, Bw] [u; d]``, ``[y; z] = [Cy; Cz] x`` (no feedthrough), the inverse of
    :func:`from_statespace`.

    Parameters
    ----------
    model : DisturbedModel
        Without input delay (a ``StateSpace`` has none: approximate it with ``control.pade``
        on ``model.replace(delay=0)``).
    inputs : sequence of str, optional
        m + q input names; default ``u[0], ..., u[m-1], d[0], ..., d[q-1]``.
    outputs : sequence of str, optional
        p + nz output names; default ``y[0], ..., y[p-1], z[0], ..., z[nz-1]``.
    states : sequence of str, optional
        n state names; default ``x[0], ...``.
    name : str, optional
        The system's name.

    Returns
    -------
    control.StateSpace

    Raises
    ------
    ArgumentTypeError
        ``model`` not a DisturbedModel, names not strings.
    ModelError
        An input delay, the wrong number of names.

    Examples
    --------
    >>> import dobsym
    >>> G = dobsym.DisturbedModel(A=[[0, 1], [0, 0]], Bu=[0, 1], Bw=[0, 1], Cy=[1, 0])
    >>> sys = dobsym.to_statespace(G)
    >>> sys.input_labels, sys.output_labels
    (['u[0]', 'd[0]'], ['y[0]', 'z[0]', 'z[1]'])

    See Also
    --------
    from_statespace : The inverse: a StateSpace as a disturbed model.
    controller_statespace : The controller's linear realisation as a StateSpace.
    """
    ct = python_control()
    if not isinstance(model, DisturbedModel):
        raise ArgumentTypeError(f"model must be a DisturbedModel; got {type(model).__name__}")
    if model.delay > 0:
        raise ModelError(f"model has an input delay h = {model.delay:g}, which a StateSpace "
                         "cannot hold: use model.replace(delay=0) (and control.pade for an "
                         "approximation of the delay)")
    m, q, p, nz, n = model.m, model.q, model.p, model.nz, model.n
    ins = _names("inputs", inputs, [f"u[{i}]" for i in range(m)] + [f"d[{i}]" for i in range(q)])
    outs = _names("outputs", outputs,
                  [f"y[{i}]" for i in range(p)] + [f"z[{i}]" for i in range(nz)])
    sts = _names("states", states, [f"x[{i}]" for i in range(n)])
    kw: dict[str, Any] = {} if name is None else {"name": name}
    return ct.ss(model.A, np.hstack([model.Bu, model.Bw]), np.vstack([model.Cy, model.Cz]),
                 np.zeros((p + nz, m + q)), inputs=ins, outputs=outs, states=sts, **kw)


# --- nonlinear plants ---------------------------------------------------------------------------


def _entries(v: ca.SX) -> np.ndarray:
    """An SX column as a numpy object array of SX scalars (what numpy-written code indexes)."""
    return np.array([v[i] for i in range(v.numel())], dtype=object)


def _as_sx(name: str, out: object, size: int) -> ca.SX:
    """The value an updfcn/outfcn returned (array of SX, numbers or an SX) as an SX column."""
    if isinstance(out, ca.SX | ca.DM):
        col = ca.vec(ca.SX(out))
    else:
        flat = np.asarray(out, dtype=object).reshape(-1)
        col = ca.vertcat(*[ca.SX(e) for e in flat]) if flat.size else ca.SX(0, 1)
    if col.numel() != size:
        raise ModelError(f"{name} must return {size} values; on CasADi symbols it returned "
                         f"{col.numel()}")
    return col


def _call_symbolic(name: str, fun: Any, *args: Any) -> Any:
    try:
        with warnings.catch_warnings():  # np.sin(SX) warns of casadi's coming numpy mode
            warnings.filterwarnings("ignore", message=r"\s*casadi: a numpy function",
                                    category=FutureWarning)
            return fun(*args)
    except Exception as exc:
        raise ArgumentTypeError(
            f"{name} must be written with operations CasADi symbols support (arithmetic, "
            "indexing x[i], numpy ufuncs such as np.sin or np.exp, np.array([...]) of the "
            "entries; no if on values, no math.*/scipy calls, no float arrays filled in "
            f"place); calling it on CasADi SX symbols failed ({type(exc).__name__}: {exc})"
        ) from exc


def _plant_params(sys: Any) -> tuple[dict[str, float], dict[str, Any], ca.SX]:
    """The nlsys' real scalar parameters (nominal values, which become the plant's ``params``),
    its parameter dict with those as SX symbols and the symbol vector p."""
    nominal = {k: float(v) for k, v in sys.params.items()
               if isinstance(k, str) and isinstance(v, int | float | np.integer | np.floating)
               and not isinstance(v, bool)}
    P = ca.SX.sym("p", len(nominal))
    symbolic = dict(sys.params)
    symbolic.update({k: P[i] for i, k in enumerate(nominal)})
    return nominal, symbolic, P


def _output_map(name: str, arg: str, sys: Any, sel: list[int],
                syms: tuple[ca.SX, ca.SX, ca.SX], u_full: np.ndarray,
                x_op: np.ndarray) -> ca.Function:
    """``x -> out(x)[sel] - out(x_op)[sel]``: the outfcn in deviation coordinates, which must
    not depend on the inputs or the time."""
    t, x, uin = syms
    if sys.outfcn is None:
        out = x
    else:
        out = _as_sx("outfcn", _call_symbolic("outfcn", sys.outfcn, t, _entries(x),
                                             _entries(uin), sys.params), sys.noutputs)
    out = out[sel]
    if ca.depends_on(out, ca.vertcat(uin, t)):
        raise ModelError(f"{arg}: the outfcn of sys depends on its inputs or on t there; a "
                         "NonlinearPlant's outputs are functions of the state x only")
    f = ca.Function("out", [x, uin], [out])
    base = np.array(f(x_op, u_full)).reshape(-1)
    return ca.Function(name, [x], [out - ca.DM(base)], ["x"], ["y" if name == "measure"
                                                                else "z"])


def plant_from_nlsys(
    sys: Any,
    *,
    x_op: ArrayLike | None = None,
    u_op: ArrayLike | None = None,
    control_inputs: Selection | None = None,
    exogenous_inputs: Selection | None = None,
    measured_outputs: Selection | None = None,
    performance_outputs: Selection | None = None,
    delay: float | None = None,
) -> NonlinearPlant:
    """A continuous python-control ``NonlinearIOSystem`` as a :class:`~dobsym.NonlinearPlant`.

    The plant's right-hand side ``(x, u, d[, p]) -> x'`` is the CasADi Function of
    ``sys.updfcn(t, x, [u; d], params)`` evaluated once on CasADi SX symbols, so the
    simulator integrates it (CVODES, RK4, C generation) like any dobsym plant.

    Limit (the honest one): ``updfcn`` (and ``outfcn``) must be written with operations that
    CasADi symbols support: arithmetic, indexing ``x[i]``, numpy ufuncs (``np.sin``,
    ``np.exp``, ``np.sqrt``, ...), ``np.array([...])`` of the entries and products with
    numeric arrays. It receives ``x`` and ``u`` as numpy object arrays of SX scalars; code
    that branches on values (``if x[0] > 0``), calls ``math``/scipy functions or fills a float
    array in place cannot be traced and is refused (ArgumentTypeError), as is a right-hand
    side that depends on ``t`` (feed time-varying signals through ``exogenous_inputs``). The
    traced function is re-checked against ``sys.dynamics`` at the operating point.

    Parameters
    ----------
    sys : control.NonlinearIOSystem
        Continuous-time (``dt = 0``).
    x_op, u_op : array_like, optional
        Operating point (plant coordinates; default zero); ``u_op`` has one entry per control
        input.
    control_inputs, exogenous_inputs : int, str or sequence of them, optional
        Inputs of ``sys`` by index or name: the control inputs u (default: every input not
        exogenous) and the exogenous inputs d of the scenario (default none). Inputs in
        neither are held at zero.
    measured_outputs, performance_outputs : int, str or sequence of them, optional
        Outputs of ``sys`` that become the plant's ``measure`` and ``output``, in deviation
        coordinates ``out(x) - out(x_op)`` (default: the design model's ``Cy (x - x_op)`` /
        ``Cz (x - x_op)``). They must depend on the state only.
    delay : float, optional
        Input delay h of the plant.

    Returns
    -------
    NonlinearPlant
        With ``state_names`` the state labels of ``sys``; the real scalar entries of
        ``sys.params`` become the plant's ``params`` (nominal values, overridable per run by
        ``simulate(..., params=...)``), other entries are passed to ``updfcn`` unchanged.

    Raises
    ------
    ArgumentTypeError
        ``sys`` not a NonlinearIOSystem, or an ``updfcn`` that cannot be traced.
    ModelError
        A discrete-time ``sys``, bad selections (naming the argument), a right-hand side that
        depends on t, outputs that depend on the inputs, a traced function that disagrees
        with ``sys.dynamics``.
    DobsymError
        python-control is not installed.

    Examples
    --------
    >>> import control
    >>> import numpy as np
    >>> import dobsym
    >>> pend = control.nlsys(lambda t, x, u, p: np.array([x[1], -np.sin(x[0]) + u[0]]),
    ...                      None, inputs=["tau"], states=["angle", "rate"], outputs=2)
    >>> plant = dobsym.plant_from_nlsys(pend)
    >>> plant.nx, plant.m, plant.state_names
    (2, 1, ('angle', 'rate'))
    >>> print(plant.rhs)
    nlsys_rhs:(x[2],u)->(xdot[2]) SXFunction

    See Also
    --------
    NonlinearPlant : The plant that is built.
    from_statespace : A python-control StateSpace as a disturbed model.
    controller_iosystem : The other direction: a dobsym controller as a python-control system.
    simulate : Closed loops on the plant.
    """
    ct = python_control()
    if not isinstance(sys, ct.NonlinearIOSystem) or isinstance(sys, ct.StateSpace):
        raise ArgumentTypeError(f"sys must be a control.NonlinearIOSystem (control.nlsys); got "
                                f"{type(sys).__name__} (for a StateSpace use "
                                "dobsym.from_statespace)")
    _continuous("sys", sys, "NonlinearIOSystem")
    nx, ni = int(sys.nstates), int(sys.ninputs)
    if nx < 1:
        raise ModelError("sys must have at least one state")
    ins = list(sys.input_labels)
    idd = _select("exogenous_inputs", exogenous_inputs, ins, sys.find_inputs, "input",
                  allow_empty=True)
    iu = (_select("control_inputs", control_inputs, ins, sys.find_inputs, "input")
          if control_inputs is not None else [i for i in range(ni) if i not in idd])
    if not iu:
        raise ModelError("control_inputs: sys has no input left for the control u")
    both = sorted(set(iu) & set(idd))
    if both:
        raise ModelError(f"control_inputs and exogenous_inputs overlap in "
                         f"{', '.join(ins[i] for i in both)}: an input is one or the other")
    m, nd = len(iu), len(idd)
    xo = np.zeros(nx) if x_op is None else as_vector("x_op", x_op, size=nx)
    uo = np.zeros(m) if u_op is None else as_vector("u_op", u_op, size=m)
    t, x, u, d = ca.SX.sym("t"), ca.SX.sym("x", nx), ca.SX.sym("u", m), ca.SX.sym("d", nd)
    uin = ca.SX.zeros(ni)
    for j, i in enumerate(iu):
        uin[i] = u[j]
    for j, i in enumerate(idd):
        uin[i] = d[j]
    nominal, sym_params, P = _plant_params(sys)
    xdot = _as_sx("updfcn", _call_symbolic("updfcn", sys.updfcn, t, _entries(x), _entries(uin),
                                           sym_params), nx)
    if ca.depends_on(xdot, t):
        raise ModelError("sys: its updfcn depends on t; a NonlinearPlant is time-invariant "
                         "(feed time-varying signals through exogenous_inputs)")
    args, names = [x, u] + ([d] if nd else []), ["x", "u"] + (["d"] if nd else [])
    if nominal:
        args, names = [*args, P], [*names, "p"]
    rhs = ca.Function("nlsys_rhs", args, [xdot], names, ["xdot"])
    u_full = np.zeros(ni)
    u_full[iu] = uo
    _recheck(sys, rhs, xo, u_full, (iu, idd), np.array(list(nominal.values())))
    maps: dict[str, ca.Function | None] = {}
    for key, arg, spec in (("measure", "measured_outputs", measured_outputs),
                           ("output", "performance_outputs", performance_outputs)):
        sel = (None if spec is None else
               _select(arg, spec, list(sys.output_labels), sys.find_outputs, "output"))
        maps[key] = None if sel is None else _output_map(key, arg, sys, sel, (t, x, uin),
                                                         u_full, xo)
    return NonlinearPlant(rhs, x_op=xo, u_op=uo, measure=maps["measure"],
                          output=maps["output"], delay=delay,
                          state_names=tuple(sys.state_labels),
                          params=nominal if nominal else None)


def _recheck(sys: Any, rhs: ca.Function, x_op: np.ndarray, u_full: np.ndarray,
             split: tuple[list[int], list[int]], p: np.ndarray) -> None:
    """ModelError when the traced rhs and ``sys.dynamics`` disagree at the operating point
    (and at a nearby point), e.g. for an updfcn that treated a symbol as a constant."""
    iu, idd = split
    rng = np.random.default_rng(0)
    for scale in (0.0, 1e-2):
        x = x_op + scale * rng.standard_normal(x_op.size)
        uf = u_full + scale * rng.standard_normal(u_full.size)
        args: list[Any] = [x, uf[iu]] + ([uf[idd]] if idd else []) + ([p] if p.size else [])
        traced = np.array(rhs(*args), dtype=float).reshape(-1)
        try:
            ref = np.asarray(sys.dynamics(0.0, x, uf), dtype=float).reshape(-1)
        except Exception as exc:  # pragma: no cover - the user's function failed on numbers
            raise ModelError(f"sys: sys.dynamics failed at the operating point ({exc})") from exc
        if not np.all(np.isfinite(traced)) and np.all(np.isfinite(ref)):
            raise ArgumentTypeError(
                "updfcn must be written with operations CasADi symbols support: traced on "
                f"CasADi symbols it gives {traced} where sys.dynamics gives {ref} at x = {x} "
                "(math.* calls, float() or a float array filled in place turn a symbol into "
                "NaN; use numpy ufuncs and np.array([...]) of the entries)")
        err = float(np.max(np.abs(traced - ref), initial=0.0))
        if not err <= 1e-9 * max(1.0, float(np.max(np.abs(ref), initial=0.0))):
            raise ModelError(f"sys: its updfcn traced on CasADi symbols differs from "
                             f"sys.dynamics by {err:.3e} at x = {x}; it must compute x' from "
                             "its arguments with operations CasADi symbols support")

