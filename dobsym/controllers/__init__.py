"""The controllers: ESO + DOBC (3.17) and the predictor controller (DOBP, Thm 5.2.1) as
CasADi Functions, the object that is simulated and shipped as C; their operating point,
limits, reference input, runtime and python-control form.
"""


# the internal API: what the other sub-packages use (dobsym re-exports the names above)
from ._base import abs_power_sum, check_controller, clamp, limits, linear_map
from ._controller import (
    Controller,
    Description,
    PredictorController,
    SampledController,
    SampledLoop,
    controller,
    predictor_controller,
)
from ._interop import controller_iosystem, controller_statespace
from ._io import (
    OperatingPoint,
    ReferenceInput,
    RestState,
    boundary_function,
    check_rate_limit,
    initial_reference,
    limit_rate,
    operating_point,
    reference_input,
    reference_samples,
    rest_state,
)
from ._persist import load, save
from ._runtime import ControllerRuntime

__all__ = [
    "Controller",
    "ControllerRuntime",
    "Description",
    "OperatingPoint",
    "PredictorController",
    "ReferenceInput",
    "RestState",
    "SampledController",
    "SampledLoop",
    "abs_power_sum",
    "boundary_function",
    "check_controller",
    "check_rate_limit",
    "clamp",
    "controller",
    "controller_iosystem",
    "controller_statespace",
    "initial_reference",
    "limit_rate",
    "limits",
    "linear_map",
    "load",
    "operating_point",
    "predictor_controller",
    "reference_input",
    "reference_samples",
    "rest_state",
    "save",
]
