"""The model layer: the LTI disturbed model (2.7)/(2.8)/(5.1), its linearization from a
nonlinear CasADi plant, the nonlinear plant a controller is simulated against, and the
python-control interop of both.
"""


from ._interop import from_statespace, plant_from_nlsys, python_control, to_statespace
from ._lti import DisturbedModel, Linearization, linearize
from ._persist import decode_model, encode_model

# the internal API: what the other sub-packages use (dobsym re-exports the names above)
from ._plant import NonlinearPlant, as_plant, symbolic_map

__all__ = [
    "DisturbedModel",
    "Linearization",
    "NonlinearPlant",
    "as_plant",
    "decode_model",
    "encode_model",
    "from_statespace",
    "linearize",
    "plant_from_nlsys",
    "python_control",
    "symbolic_map",
    "to_statespace",
]
