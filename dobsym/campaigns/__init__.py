"""Campaigns: many closed loops of :func:`dobsym.simulate` (parameter sets x noise seeds),
on threads, processes or Dask, with a resumable cache of chunk results.
"""


from ._campaign import CampaignResult, campaign

# the internal API: what the other sub-packages use (dobsym re-exports the names above)
from ._result import FanSpec, fan_spec

__all__ = [
    "CampaignResult",
    "FanSpec",
    "campaign",
    "fan_spec",
]
