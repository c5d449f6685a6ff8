"""The thesis case studies, one module each (acceptance tests of dobsym).

Each function returns a frozen :class:`CaseStudy` with ``.model`` (the LTI disturbed model,
obtained by :func:`dobsym.linearize` of the nonlinear plant), ``.params`` (the tables' values)
and the nonlinear plant as CasADi Functions with its operating point.
"""

from ._base import CaseStudy
from .coupled_scalar_study import coupled_scalar
from .delayed_oscillator_study import delayed_oscillator
from .glucose_study import GLUCOSE_MEALS, GLUCOSE_PARAMS, glucose, meal_appearance
from .maglev_study import MAGLEV_PARAMS, maglev

__all__ = [
    "CaseStudy",
    "GLUCOSE_MEALS",
    "GLUCOSE_PARAMS",
    "MAGLEV_PARAMS",
    "coupled_scalar",
    "delayed_oscillator",
    "glucose",
    "maglev",
    "meal_appearance",
]
