"""The Ray Tune callback of a sweep, in its own module so importing the engine imports no Ray.

Tune pickles the callback with its experiment state; it holds nothing and reports to the
running sweep's progress (`ACTIVE`, set by exo_rt.sweep.engine), so a restored experiment
reports to the new run.
"""

from __future__ import annotations

from typing import Any

from ray.tune import Callback

ACTIVE: Any = None


class ProgressCallback(Callback):
    def on_trial_result(self, iteration: int, trials: Any, trial: Any, result: dict, **info: Any) -> None:
        if ACTIVE is not None:
            ACTIVE.on_result(trial.trial_id, trial.config, result)
