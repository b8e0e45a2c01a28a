"""State models.  Each module holds one model's transition, measurement and analytic F, G, H."""

from jaxnav.models import basic, eskf, two_level
from jaxnav.models.base import FilterParams, InitStd, Model, default_init_std, default_params

MODELS = {
    "basic": basic.MODEL,
    "two_level": two_level.MODEL,
    "two_level_paper": two_level.PAPER_MODEL,
    "two_level_verbatim": two_level.VERBATIM_MODEL,
    "eskf": eskf.MODEL,
}

__all__ = ["MODELS", "Model", "FilterParams", "InitStd", "default_params", "default_init_std"]
