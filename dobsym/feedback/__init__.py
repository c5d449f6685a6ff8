"""The DOBC feedback laws: the optimal-approximating DOBC of Thm 3.3.1 (continuous and
sampled, with reference tracking), the classical rejection baseline (3.24)/(3.29), the
preview-optimal control (3.9) it approximates, and the reference pre-filter.
"""


# the internal API: what the other sub-packages use (dobsym re-exports the names above)
from ._dobc import (
    DOBC,
    check_detectable,
    check_stabilizable,
    dobc,
    rejection_gain,
    uncontrollable_block,
)
from ._dobc_reference import check_reference, continuous_reference_gains, sampled_reference_gains
from ._dobc_sampled import SampledGains, discretized_problem, sampled_gains
from ._persist import decode_dobc, encode_dobc
from ._preview import (
    Disturbance,
    PreviewControl,
    PreviewLaw,
    PreviewTrajectory,
    Signal,
    default_horizon,
    preview_control,
    preview_control_trajectory,
    preview_law,
)
from ._reference_filter import ReferenceFilter, reference_filter

__all__ = [
    "DOBC",
    "Disturbance",
    "PreviewControl",
    "PreviewLaw",
    "PreviewTrajectory",
    "ReferenceFilter",
    "SampledGains",
    "Signal",
    "check_detectable",
    "check_reference",
    "check_stabilizable",
    "continuous_reference_gains",
    "decode_dobc",
    "default_horizon",
    "discretized_problem",
    "dobc",
    "encode_dobc",
    "preview_control",
    "preview_control_trajectory",
    "preview_law",
    "reference_filter",
    "rejection_gain",
    "sampled_gains",
    "sampled_reference_gains",
    "uncontrollable_block",
]
