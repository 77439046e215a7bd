"""Scoring a trial: its objective over the worst case of its runs, the constraints in every run.

Pure functions of the rows (exo_rt.sim.batch.flat_metrics plus the run's error) and the sweep's
Objective and Constraints (exo_rt.sweep.spec):
- worst case: the largest value over the runs for goal "min", the smallest for "max"; a run
  whose value is missing or NaN (it failed or went unstable) is the worst possible (±inf);
- a constraint applies to every run that has the metric (reconverge_seconds only exists for
  loads with a change); a present but NaN value violates it; a run that failed violates
  every constraint; `stable == true` is always one of them;
- score (what the search sees, finite for Optuna): the worst-case objective when feasible and
  finite, otherwise ±(PENALTY + total violation), so every feasible trial beats every
  infeasible one and less violation beats more.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

from exo_rt.sweep.spec import Constraint, Objective

__all__ = ["PENALTY", "TrialScore", "score_trial", "worst", "pareto_mask"]

PENALTY = 1.0e6


class TrialScore(dict):
    """{score, objective_worst, feasible, violation, violated} of one trial."""


def _value(row: Mapping[str, Any], metric: str) -> float:
    v = row.get(metric)
    if v is None or row.get("error"):
        return math.nan
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def worst(rows: Sequence[Mapping[str, Any]], metric: str, goal: str = "min") -> float:
    """The worst value of a metric over the runs (module docstring)."""
    bad = math.inf if goal == "min" else -math.inf
    vals = [_value(r, metric) for r in rows]
    vals = [bad if math.isnan(v) else v for v in vals]
    if not vals:
        return bad
    return max(vals) if goal == "min" else min(vals)


def score_trial(rows: Sequence[Mapping[str, Any]], objective: Objective,
                constraints: Sequence[Constraint]) -> TrialScore:
    obj = worst(rows, objective.metric, objective.goal)
    violation = 0.0
    violated: list[str] = []
    for c in constraints:
        v_c = 0.0
        for r in rows:
            if r.get("error"):
                v_c += 1.0
            elif c.metric in r:
                v_c += c.violation(r[c.metric])
        if v_c > 0:
            violated.append(c.text())
            violation += v_c
    feasible = violation == 0.0 and math.isfinite(obj)
    sign = 1.0 if objective.goal == "min" else -1.0
    score = obj if feasible else sign * (PENALTY + violation + (0.0 if math.isfinite(obj) else 1.0))
    return TrialScore(score=float(score), objective_worst=float(obj), feasible=bool(feasible),
                      violation=float(violation), violated="; ".join(violated))


def pareto_mask(x: Sequence[float], y: Sequence[float]) -> list[bool]:
    """True for points no other point beats in both coordinates (both minimised)."""
    pts = list(zip(x, y))
    out = []
    for i, (a, b) in enumerate(pts):
        if not (math.isfinite(a) and math.isfinite(b)):
            out.append(False)
            continue
        dominated = any(c <= a and d <= b and (c < a or d < b)
                        for j, (c, d) in enumerate(pts) if j != i and math.isfinite(c) and math.isfinite(d))
        out.append(not dominated)
    return out
