"""The high-order extended state observer (ESO) of Sec. 3.4, eqs. (3.17)-(3.19): the
augmented model, pole placement, the Kalman gain and the sampled (discrete) observer.
"""


from ._discrete import (
    FORMS,
    augmented_zoh,
    check_form,
    discrete_realisation,
    kalman_gain,
    place_sampled,
)

# the internal API: what the other sub-packages use (dobsym re-exports the names above)
from ._eso import ESO, DiscreteObserver, ObserverGain, check_gain

__all__ = [
    "DiscreteObserver",
    "ESO",
    "FORMS",
    "ObserverGain",
    "augmented_zoh",
    "check_form",
    "check_gain",
    "discrete_realisation",
    "kalman_gain",
    "place_sampled",
]
