"""The law registry: build a control law by name (`make_law`).

Its own module so that `exo_rt.control.laws` and `exo_rt.control.baselines` (which builds on the
laws) never import each other (issue 13).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from exo_rt.control.adaptation import AdaptationSettings
from exo_rt.control.baselines import LuMengLaw
from exo_rt.control.laws import AdaptiveLaw, CommonLaw, FixedLoadLaw, NoControl, ProposedLaw
from exo_rt.control.types import ImpedanceParams

LAW_NAMES: tuple[str, ...] = ("proposed", "common", "ls_paper", "ls_safeguarded", "lu_meng",
                              "fixed_load", "no_control")
_LAW_NAMES = LAW_NAMES


def _coerce(value: Any, cls: type, key: str) -> Any:
    if value is None or isinstance(value, cls):
        return value
    if isinstance(value, dict):
        try:
            return cls(**value)
        except TypeError as exc:
            raise ValueError(f"make_law: settings[{key!r}]: {exc}") from None
    raise ValueError(f"make_law: settings[{key!r}] must be a {cls.__name__} or a dict, "
                     f"got {type(value).__name__}")


def make_law(name: str, robot: Any, dt: float, **settings: Any) -> Any:
    """Build a law by name: proposed, common, ls_paper, ls_safeguarded, lu_meng, fixed_load,
    no_control.

    settings: impedance (ImpedanceParams or dict), adaptation (AdaptationSettings or dict; its
    mode is set by the name for ls_*), p (model load for proposed/common, the fixed wrong load for
    fixed_load, default the paper's p̂(0)), gamma (Lu-Meng gain), check_inputs (bool).
    """
    allowed = {"impedance", "adaptation", "p", "gamma", "check_inputs"}
    unknown = sorted(set(settings) - allowed)
    if unknown:
        raise ValueError(f"make_law({name!r}): unknown settings {unknown}; allowed {sorted(allowed)}")
    if name not in _LAW_NAMES:
        raise ValueError(f"make_law: unknown law {name!r}; choose one of {list(_LAW_NAMES)}")
    imp = _coerce(settings.get("impedance"), ImpedanceParams, "impedance")
    adapt = _coerce(settings.get("adaptation"), AdaptationSettings, "adaptation")
    check = bool(settings.get("check_inputs", True))
    p = settings.get("p")
    if name == "proposed":
        return ProposedLaw(robot, dt, imp, p, check)
    if name == "common":
        return CommonLaw(robot, dt, imp, p, check)
    if name == "no_control":
        return NoControl(robot, dt, imp, check)
    if name == "fixed_load":
        wrong = p if p is not None else (adapt or AdaptationSettings()).p_hat0
        return FixedLoadLaw(robot, dt, np.asarray(wrong, dtype=np.float64), imp, check)
    if name in ("ls_paper", "ls_safeguarded"):
        mode = "paper" if name == "ls_paper" else "safeguarded"
        base = adapt or AdaptationSettings()
        fields = {k: getattr(base, k) for k in base.__dataclass_fields__}
        fields["mode"] = mode
        return AdaptiveLaw(robot, dt, imp, AdaptationSettings(**fields), check)
    kwargs = {} if settings.get("gamma") is None else {"gamma": settings["gamma"]}
    return LuMengLaw(robot, dt, imp, adapt, check_inputs=check, **kwargs)
