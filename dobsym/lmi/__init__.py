"""LMI regions (Chilali & Gahinet 1996) and the LMI designs of the high-order ESO gain:
Lemma 3.4.1 for the continuous observer and its discrete counterpart, on cvxpy.
"""


from ._continuous import (
    Disk,
    HalfPlane,
    Intersection,
    LMIRegion,
    ObserverLMI,
    Sector,
    lmi_observer_gain,
)

# the internal API: what the other sub-packages use (dobsym re-exports the names above)
from ._discrete import lmi_observer_gain_sampled

__all__ = [
    "Disk",
    "HalfPlane",
    "Intersection",
    "LMIRegion",
    "ObserverLMI",
    "Sector",
    "lmi_observer_gain",
    "lmi_observer_gain_sampled",
]
