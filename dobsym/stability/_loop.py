"""The closed loop (4.6) of a DOBC whose disturbance is coupled to the state (thesis Ch. 4).

When the disturbance of the design model is really a modelling error, ``w = w(x, w~(t))`` depends
on the state and the law (4.2) ``u = Kx x_hat + K_{w,0} w_hat`` closes a second loop through it.
With the ESO (3.17a) for r = 0 and ``xi = [x; e_eta]``, ``e_eta = eta - eta_hat`` (4.3), the loop is
(4.6)

    xi' = Phi_c xi + Gamma_1 w + Gamma_2 w',

    Phi_c = [[A + Bu Kx, Bu E_eta], [0, A_bar - L C_bar]],   E_eta = -[Kx, K_{w,0}],
    Gamma_1 = [Bu K_{w,0} + Bw; 0],   Gamma_2 = [0; B_bar_f],

and ``w' = dw/dx x' + dw/dw~ w~'`` with ``x' = Delta_xi xi + Delta_w w`` (Annex 1),
``Delta_xi = [A + Bu Kx, Bu E_eta]``, ``Delta_w = Bu K_{w,0} + Bw`` (the thesis' Delta_f).
:class:`CouplingBounds` holds the bounds of Assumption 4.1 on ``w(x, w~)``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .._validation import as_matrix, check_instance, check_positive
from ..errors import DesignError, ModelError
from ..model import DisturbedModel
from ..observer import ESO

__all__ = ["ClosedLoop", "CoupledLoop", "CouplingBounds", "closed_loop", "coupled_loop"]


@dataclass(frozen=True, eq=False)
class CoupledLoop:
    """Matrices of the closed loop (4.6) of the law (4.2) with the ESO (3.17a), r = 0.

    The Chapter 4 loop of plant + ESO + DOBC whose disturbance is coupled to the state; build
    it with :func:`coupled_loop`.

    Attributes: the design ``model`` (4.1), the ``eso`` (r = 0) and its gain ``L`` (n + q, p);
    the gains ``Kx`` (m, n), ``Kw0`` (m, q) and ``E_eta = -[Kx, K_{w,0}]`` (4.5); ``Phi_c``
    (2n + q, 2n + q), ``Gamma_1``, ``Gamma_2`` (2n + q, q) of (4.6); ``Delta_xi`` (n, 2n + q) and
    ``Delta_w`` (n, q) with ``x' = Delta_xi xi + Delta_w w`` (the thesis also writes Delta_f);
    the sizes ``n``, ``q`` and ``size = 2n + q``.
    """

    model: DisturbedModel
    eso: ESO
    L: np.ndarray
    Kx: np.ndarray
    Kw0: np.ndarray
    E_eta: np.ndarray
    Phi_c: np.ndarray
    Gamma_1: np.ndarray
    Gamma_2: np.ndarray
    Delta_xi: np.ndarray
    Delta_w: np.ndarray
    n: int
    q: int
    size: int

    @property
    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues of Phi_c: those of A + Bu Kx and of A_bar - L C_bar."""
        return np.linalg.eigvals(self.Phi_c)


#: Deprecated name of :class:`CoupledLoop` (kept for one release).
ClosedLoop = CoupledLoop


def check_loop(loop: object) -> CoupledLoop:
    """Return ``loop``, or raise :class:`~dobsym.ArgumentTypeError` unless it is a CoupledLoop."""
    return check_instance("loop", loop, CoupledLoop, what="CoupledLoop (dobsym.coupled_loop)")


def check_loop_inputs(
    model: DisturbedModel, Kx: ArrayLike, Kw0: ArrayLike, eso: ESO, L: ArrayLike
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Validate the plant, gains and ESO of (4.2)/(3.17a); return ``(Kx, Kw0, F, L)`` arrays,
    ``F = A_bar - L C_bar`` the ESO's error matrix."""
    check_instance("model", model, DisturbedModel)
    check_instance("eso", eso, ESO, what="dobsym.ESO")
    if eso.r != 0:
        raise DesignError(
            f"Thm 4.2.1 is stated for the ESO with r = 0; got r = {eso.r}. For r > 0 the loop "
            "would be driven by w', ..., w^(r+1), whose bounds Assumption 4.1 does not give "
            "(build the ESO with dobsym.ESO(model, 0))"
        )
    same = (eso.n, eso.q, eso.m, eso.p) == (model.n, model.q, model.m, model.p) and all(
        np.array_equal(getattr(eso.model, k), getattr(model, k)) for k in ("A", "Bu", "Bw", "Cy")
    )
    if not same:
        raise ModelError(
            f"eso was built for another model ({eso!r}); build it with dobsym.ESO(model, 0)"
        )
    n, m, q = model.n, model.m, model.q
    Kx_ = as_matrix("Kx", Kx, rows=m, cols=n, rows_label=f"m = {m}", cols_label=f"n = {n}",
                    vector="row")
    Kw_ = as_matrix("Kw0", Kw0, rows=m, cols=q, rows_label=f"m = {m}", cols_label=f"q = {q}",
                    vector="row")
    F = eso.error_matrix(L)
    L_ = as_matrix("L", L, rows=eso.l, cols=eso.p)
    return Kx_, Kw_, F, L_


def coupled_loop(
    model: DisturbedModel, Kx: ArrayLike, Kw0: ArrayLike, eso: ESO, L: ArrayLike
) -> CoupledLoop:
    """Closed-loop matrices (4.6) for ``u = Kx x_hat + K_{w,0} w_hat`` (4.2) and the ESO (3.17a).

    The loop of plant + ESO + DOBC of Chapter 4, with the disturbance coupled to the state.
    Any gains are accepted (the thesis' example uses the hand-picked Kx = -2, K_{w,0} = -1; a
    :class:`dobsym.DOBC` passes in as ``design.Kx, design.Kw[0]``).

    Supported: the ESO with r = 0, as in Thm 4.2.1. r > 0 is refused: the estimation error would
    then be driven by ``w^{(r+1)}`` and the law would feed ``w', ..., w^{(r)}`` into x', whose
    bounds involve higher derivatives of ``w(x, w~)`` (second partial derivatives, ``x''``) that
    Assumption 4.1 does not provide, so the S-procedure step of Annex 1 does not carry over
    without a new assumption.

    Parameters
    ----------
    model : DisturbedModel
        The design model (4.1).
    Kx, Kw0 : array_like
        The gains of (4.2), m x n and m x q.
    eso : ESO
        ``dobsym.ESO(model, 0)``.
    L : array_like
        The ESO gain, (n + q) x p.

    Returns
    -------
    CoupledLoop

    Raises
    ------
    ModelError
        Gains or L of the wrong shape, or an ESO of another model.
    ArgumentTypeError
        ``model`` not a DisturbedModel or ``eso`` not an ESO.
    DesignError
        An ESO with r > 0.

    Examples
    --------
    >>> import dobsym
    >>> m = dobsym.examples.coupled_scalar().model
    >>> loop = dobsym.coupled_loop(m, -2.0, -1.0, dobsym.ESO(m, 0), [[41.0], [400.0]])
    >>> loop.Phi_c.tolist()
    [[-1.0, 2.0, 1.0], [0.0, -40.0, 1.0], [0.0, -400.0, 0.0]]

    See Also
    --------
    stability_certificate : Thm 4.2.1 on the loop.
    certify_coupling : The certificate for given coupling bounds.
    max_coupling : The largest coupling the loop is certified for.
    instability_threshold : The coupling at which the loop loses stability.
    """
    Kx_, Kw_, F, L_ = check_loop_inputs(model, Kx, Kw0, eso, L)
    n, q = model.n, model.q
    E_eta = -np.hstack([Kx_, Kw_])
    Acl = model.A + model.Bu @ Kx_
    Phi_c = np.block([[Acl, model.Bu @ E_eta], [np.zeros((n + q, n)), F]])
    Delta_w = model.Bu @ Kw_ + model.Bw
    Gamma_1 = np.vstack([Delta_w, np.zeros((n + q, q))])
    Gamma_2 = np.vstack([np.zeros((n, q)), eso.Bw])
    Delta_xi = Phi_c[:n, :].copy()
    arrays = (L_, Kx_, Kw_, E_eta, Phi_c, Gamma_1, Gamma_2, Delta_xi, Delta_w)
    for a in arrays:
        a.flags.writeable = False
    return CoupledLoop(model, eso, *arrays, n=n, q=q, size=2 * n + q)


def closed_loop(
    model: DisturbedModel, Kx: ArrayLike, Kw0: ArrayLike, eso: ESO, L: ArrayLike
) -> CoupledLoop:
    """Deprecated name of :func:`coupled_loop` (4.6); kept for one release.

    Issues a :class:`DeprecationWarning` and returns ``coupled_loop(model, Kx, Kw0, eso, L)``.

    Parameters
    ----------
    model : DisturbedModel
        The design model (4.1).
    Kx, Kw0 : array_like
        The gains of (4.2), m x n and m x q.
    eso : ESO
        ``dobsym.ESO(model, 0)``.
    L : array_like
        The ESO gain, (n + q) x p.

    Returns
    -------
    CoupledLoop

    See Also
    --------
    coupled_loop : The name to use.
    """
    warnings.warn(
        "dobsym.closed_loop is deprecated and will be removed in the next release; use "
        "dobsym.coupled_loop (same arguments, returns a CoupledLoop)",
        DeprecationWarning,
        stacklevel=2,
    )
    return coupled_loop(model, Kx, Kw0, eso, L)


@dataclass(frozen=True)
class CouplingBounds:
    """The bounds of Assumption 4.1, valid for ``|x| <= rho``.

    ``|w| <= beta_w``, ``|w~'| <= beta_wdot``, ``|dw/dx| <= beta_dx``, ``|dw/dw~| <= beta_dw``
    (beta_w is the thesis' beta_f of (4.9)). All must be finite and >= 0, and ``beta_w`` or
    ``beta_dw * beta_wdot`` must be > 0 (otherwise w = 0 and there is nothing to bound).
    Raises :class:`~dobsym.ModelError` otherwise.
    """

    beta_w: float
    beta_wdot: float
    beta_dx: float
    beta_dw: float

    def __post_init__(self) -> None:
        for name in ("beta_w", "beta_wdot", "beta_dx", "beta_dw"):
            v = check_positive(name, getattr(self, name), allow_zero=True)
            object.__setattr__(self, name, v)
        if self.beta_w == 0 and self.beta_dw * self.beta_wdot == 0:
            raise ModelError(
                "beta_w and beta_dw * beta_wdot are both 0: the disturbance is zero and Thm "
                "4.2.1 reduces to Phi_c being Hurwitz"
            )

    @property
    def alpha_2(self) -> float:
        """Bound ``beta_dw beta_wdot`` of ``g_2 = dw/dw~ w~'`` in Lemma 4.2.1."""
        return self.beta_dw * self.beta_wdot
