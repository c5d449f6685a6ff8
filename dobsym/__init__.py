"""dobsym: disturbance-observer-based control, from an uncertain plant to deployable C.

Implements the methods of "Novel Strategies to design Controllers and State-Predictors based on
Disturbance Observers": the optimal-approximating DOBC (Thm 3.3.1), high-order ESOs
(Lemma 3.4.1), the DOBP (Thm 5.2.1) and the stability certificate (Thm 4.2.1).
"""

from . import examples, lmi, noise
from ._controller import (
    Controller,
    Description,
    PredictorController,
    SampledController,
    SampledLoop,
    controller,
    predictor_controller,
)
from ._controller_io import OperatingPoint, RestState
from ._dobc import DOBC, dobc, rejection_gain
from ._interop_controller import controller_iosystem, controller_statespace
from ._interop_model import from_statespace, plant_from_nlsys, to_statespace
from ._reference_filter import ReferenceFilter, reference_filter
from ._runtime import ControllerRuntime
from ._simulate import IntegratorOptions, SimulationDiverged, SimulationResult, simulate
from ._tuning import TuningObjective, TuningProblem, TuningResult, tune, tuning_problem
from ._tuning_space import DesignSpace, design_space
from ._version import __version__ as __version__
from .campaigns import CampaignResult, campaign
from .codegen import CPackage, generate_c
from .errors import (
    ArgumentTypeError,
    CBuildError,
    DesignError,
    DobsymError,
    ModelError,
    OptionError,
    SolverError,
)
from .lmi import Disk, HalfPlane, Intersection, LMIRegion, ObserverLMI, Sector, lmi_observer_gain
from .model import DisturbedModel, Linearization, linearize
from .observer import ESO, ObserverGain
from .ocp import (
    BackwardSweep,
    ClosedLoopCost,
    PreviewOCPSolution,
    backward_sweep,
    closed_loop_cost,
    solve_preview_ocp,
)
from .plant import NonlinearPlant
from .predictor import (
    DOBP,
    ControlHistory,
    LechappePredictor,
    SanzPredictor,
    dobp,
    dobp_observer_gain,
    lechappe_predictor,
    sanz_predictor,
)
from .preview import (
    PreviewControl,
    PreviewLaw,
    PreviewTrajectory,
    preview_control,
    preview_control_trajectory,
    preview_law,
)
from .stability import (
    ClosedLoop,
    CoupledLoop,
    CouplingBounds,
    CouplingCheck,
    EllipsoidSolution,
    StabilityCertificate,
    certify_coupling,
    check_solution,
    closed_loop,
    coupled_loop,
    instability_threshold,
    max_coupling,
    stability_certificate,
)
from .verify import (
    ClosedLoopTrace,
    CRun,
    CVerification,
    record_trace,
    roundoff_bound,
    run_c,
    verify_c,
)

__all__ = [
    "ArgumentTypeError",
    "CBuildError",
    "CPackage",
    "ClosedLoopTrace",
    "CRun",
    "CVerification",
    "Description",
    "OptionError",
    "SampledController",
    "SampledLoop",
    "generate_c",
    "record_trace",
    "roundoff_bound",
    "run_c",
    "verify_c",
    "Controller",
    "DOBC",
    "ESO",
    "DesignError",
    "DisturbedModel",
    "DobsymError",
    "Linearization",
    "ModelError",
    "SolverError",
    "controller",
    "PredictorController",
    "predictor_controller",
    "dobc",
    "examples",
    "linearize",
    "rejection_gain",
    "lmi",
    "noise",
    "ObserverLMI",
    "ObserverGain",
    "Disk",
    "HalfPlane",
    "Intersection",
    "LMIRegion",
    "Sector",
    "lmi_observer_gain",
    "BackwardSweep",
    "ClosedLoopCost",
    "PreviewOCPSolution",
    "backward_sweep",
    "closed_loop_cost",
    "solve_preview_ocp",
    "PreviewControl",
    "PreviewLaw",
    "PreviewTrajectory",
    "preview_control",
    "preview_control_trajectory",
    "preview_law",
    "DOBP",
    "ControlHistory",
    "LechappePredictor",
    "SanzPredictor",
    "dobp",
    "dobp_observer_gain",
    "lechappe_predictor",
    "sanz_predictor",
    "IntegratorOptions",
    "NonlinearPlant",
    "SimulationDiverged",
    "SimulationResult",
    "CampaignResult",
    "campaign",
    "DesignSpace",
    "TuningObjective",
    "TuningProblem",
    "TuningResult",
    "design_space",
    "tune",
    "tuning_problem",
    "simulate",
    "ClosedLoop",
    "CoupledLoop",
    "CouplingBounds",
    "CouplingCheck",
    "EllipsoidSolution",
    "StabilityCertificate",
    "certify_coupling",
    "check_solution",
    "closed_loop",
    "coupled_loop",
    "instability_threshold",
    "max_coupling",
    "stability_certificate",
    "ReferenceFilter",
    "ControllerRuntime",
    "OperatingPoint",
    "RestState",
    "reference_filter",
    "controller_iosystem",
    "controller_statespace",
    "from_statespace",
    "plant_from_nlsys",
    "to_statespace",
]
