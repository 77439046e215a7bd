"""Pure controllers: impedance generator (eq. 5), laws (eqs. 3, 7, 12), LS adaptation (eq. 27),
regressor filter (eqs. 34, 35) and the Lu-Meng baseline. No I/O, no clocks."""

from exo_rt.control.adaptation import (AdaptationSettings, LSAdaptation, is_physical,
                                       project_physical)
from exo_rt.control.baselines import LuMengLaw
from exo_rt.control.filters import FilterParams, RegressorFilter
from exo_rt.control.impedance import DesiredImpedance
from exo_rt.control.laws import AdaptiveLaw, CommonLaw, FixedLoadLaw, NoControl, ProposedLaw
from exo_rt.control.registry import LAW_NAMES, make_law
from exo_rt.control.types import ControlInput, ControlOutput, ImpedanceParams

__all__ = [
    "AdaptationSettings", "AdaptiveLaw", "LAW_NAMES", "CommonLaw", "ControlInput", "ControlOutput",
    "DesiredImpedance", "FilterParams", "FixedLoadLaw", "ImpedanceParams", "LSAdaptation",
    "LuMengLaw", "NoControl", "ProposedLaw", "RegressorFilter", "is_physical", "make_law",
    "project_physical",
]
