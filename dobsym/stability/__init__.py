"""Closed-loop stability of a DOBC with state-coupled disturbances (thesis Ch. 4, Thm 4.2.1).

* the loop: :func:`coupled_loop` builds the closed loop (4.6) of plant + ESO (r = 0) + DOBC
  (:class:`CoupledLoop`); :class:`CouplingBounds` holds the bounds of Assumption 4.1;
* the certificate: :func:`stability_certificate` solves (4.8)-(4.9) with (4.10)-(4.11)
  (:class:`StabilityCertificate`; E_0 by (4.11) as printed, ``P_0 = alpha P``, min gamma, or by
  ``objective_0="lambda_max"``); :func:`lmi_matrix` and :func:`check_solution` rebuild and
  re-check (4.8)-(4.9) for given values (:class:`EllipsoidSolution`);
* the searches: :func:`certify_coupling` (:class:`CouplingCheck`) and :func:`max_coupling` over
  the coupling level, :func:`instability_threshold` of the true loop (Sec. 4.4.2).

``closed_loop`` / ``ClosedLoop`` are the deprecated names of ``coupled_loop`` / ``CoupledLoop``,
kept for one release.
"""

from __future__ import annotations

from ._certificate import (
    EllipsoidSolution,
    StabilityCertificate,
    check_solution,
    lmi_matrix,
    stability_certificate,
)
from ._loop import ClosedLoop, CoupledLoop, CouplingBounds, closed_loop, coupled_loop
from ._search import CouplingCheck, certify_coupling, instability_threshold, max_coupling

__all__ = [
    "ClosedLoop",
    "CoupledLoop",
    "CouplingBounds",
    "CouplingCheck",
    "EllipsoidSolution",
    "StabilityCertificate",
    "check_solution",
    "certify_coupling",
    "closed_loop",
    "coupled_loop",
    "instability_threshold",
    "lmi_matrix",
    "max_coupling",
    "stability_certificate",
]
