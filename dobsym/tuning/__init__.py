"""Differentiable tuning of the sampled ESO + DOBC design: a design space, a training
population, and the gradient of the closed-loop cost through the simulated loop.
"""


from ._space import DesignSpace, design_space
from ._tune import TuningObjective, TuningProblem, TuningResult, tune, tuning_problem

__all__ = [
    "DesignSpace",
    "TuningObjective",
    "TuningProblem",
    "TuningResult",
    "design_space",
    "tune",
    "tuning_problem",
]
