"""A sweep's results: the table of every run, the robust choice as a daemon config, figures.

- DIR/trials.parquet and DIR/trials.csv: one row per run (trial x case): the trial's settings
  (`setting:<key>`), the case (user, height, mass, load, speed, seed), every metric of
  exo_rt.sim.batch.flat_metrics, where it ran (node_id, node_ip, host, pid), wall times, and the
  trial's score (`trial_*`).
- DIR/best.toml: the sweep's base daemon config with the settings of the robust choice (the
  trial whose worst case over users, loads, speeds and seeds scores best, feasible trials first),
  relative paths made absolute so it loads from DIR; written with tomli-w. Without a base config:
  DIR/best-settings.toml with the chosen settings only.
- DIR/figures/pareto.png: worst-case interface RMS ratio (or interface RMS) against worst-case
  tracking RMS per trial, the Pareto front joined, the choice marked; DIR/figures/setting-*.png:
  the objective's worst case against each swept setting.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

from exo_rt.sweep.scoring import pareto_mask, worst
from exo_rt.sweep.spec import SweepSpec

__all__ = ["trials_frame", "write_table", "choose", "write_best", "write_figures", "summary"]

_FIRST = ("trial_id", "trial", "user", "user_height", "user_mass", "load", "load_mass",
          "load_change_at", "speed_scale", "seed", "law")
_LAST = ("node_id", "node_ip", "host", "pid", "wall_seconds", "sim_wall_seconds",
         "trial_wall_seconds", "trial_score", "trial_objective_worst", "trial_feasible",
         "trial_violation", "trial_violated", "error")


def _ordered(records: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    return sorted(records, key=lambda r: r["trial_id"])


def trials_frame(records: Sequence[Mapping[str, Any]]) -> Any:
    """The pandas DataFrame of every run (module docstring)."""
    import pandas as pd

    rows = []
    for i, rec in enumerate(_ordered(records)):
        for row in rec["rows"]:
            r = dict(row)
            r.update(trial_id=rec["trial_id"], trial=i, trial_score=rec["score"],
                     trial_objective_worst=rec["objective_worst"], trial_feasible=rec["feasible"],
                     trial_violation=rec["violation"], trial_violated=rec["violated"],
                     trial_wall_seconds=rec["trial_wall_seconds"])
            rows.append(r)
    df = pd.DataFrame(rows)
    if df.empty:
        return df
    settings = sorted(c for c in df.columns if c.startswith("setting:"))
    first = [c for c in _FIRST if c in df.columns] + settings
    last = [c for c in _LAST if c in df.columns]
    middle = [c for c in df.columns if c not in first and c not in last]
    return df[first + middle + last]


def write_table(records: Sequence[Mapping[str, Any]], out: Path) -> Any:
    df = trials_frame(records)
    df.to_parquet(out / "trials.parquet", index=False)
    df.to_csv(out / "trials.csv", index=False)
    return df


def choose(records: Sequence[Mapping[str, Any]], goal: str) -> Mapping[str, Any] | None:
    """The robust choice: feasible trials first, then the best worst-case score."""
    if not records:
        return None
    sign = 1.0 if goal == "min" else -1.0
    return min(_ordered(records), key=lambda r: (not r["feasible"], sign * r["score"]))


def _absolute_paths(doc: Any, base: Path) -> Any:
    """Every relative string of a daemon config that names an existing file or folder beside its
    original (DBCs, the signal map, a robot folder) made absolute, so
    DIR/best.toml works from DIR; bare names (``"exo7"``, ``"fd"``) are left alone."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            doc[k] = _absolute_paths(v, base)
        return doc
    if isinstance(doc, list):
        return [_absolute_paths(v, base) for v in doc]
    if isinstance(doc, str) and doc and not Path(doc).is_absolute() and ("/" in doc or "." in doc):
        p = base / doc
        if p.exists():
            return str(p.resolve())
    return doc


def write_best(spec: SweepSpec, best: Mapping[str, Any], out: Path) -> Path:
    """DIR/best.toml (module docstring); returns the path written."""
    import tomli_w

    point = best["point"]
    status = "feasible" if best["feasible"] else f"NO FEASIBLE TRIAL; least violation: {best['violated']}"
    head = [f"# exo-rt sweep {spec.path.name}: robust choice, trial {best['trial_id']} ({status})",
            f"# worst case over {len(spec.cases)} case(s): {spec.objective.metric} = "
            f"{best['objective_worst']:.6g} ({spec.objective.goal})"]
    head += [f"# {k} = {v!r}" for k, v in point.items()]
    if spec.base_doc is None:
        path = out / "best-settings.toml"
        body = tomli_w.dumps({"settings": {k: v for k, v in point.items()}})
    else:
        path = out / "best.toml"
        doc = copy.deepcopy(spec.config_for(point))
        _absolute_paths(doc, spec.base_path.parent)
        head.insert(1, f"# base config: {spec.base_path}")
        body = tomli_w.dumps(doc)
    path.write_text("\n".join(head) + "\n\n" + body)
    return path


def _trial_worst(records: Sequence[Mapping[str, Any]], metric: str) -> list[float]:
    return [worst(rec["rows"], metric, "min") for rec in _ordered(records)]


def write_figures(spec: SweepSpec, records: Sequence[Mapping[str, Any]], out: Path,
                  best: Mapping[str, Any] | None) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs = out / "figures"
    figs.mkdir(exist_ok=True)
    recs = _ordered(records)
    if not recs:
        return []
    has_ratio = any("interface_ratio_max" in row for rec in recs for row in rec["rows"])
    xm = "interface_ratio_max" if has_ratio else "interface_rms_max"
    x = _trial_worst(recs, xm)
    y = _trial_worst(recs, "tracking_rms_max")
    feas = [bool(r["feasible"]) for r in recs]
    front = pareto_mask(x, y)
    paths = []
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    for ok, mk, lab in ((True, "o", "feasible"), (False, "x", "infeasible")):
        pts = [(a, b) for a, b, f in zip(x, y, feas) if f == ok and math.isfinite(a) and math.isfinite(b)]
        if pts:
            ax.scatter(*zip(*pts), marker=mk, label=f"trial ({lab})", alpha=0.75)
    fr = sorted((a, b) for a, b, m in zip(x, y, front) if m)
    if fr:
        ax.plot(*zip(*fr), "k--", lw=1, label="Pareto front")
    if best is not None:
        i = [r["trial_id"] for r in recs].index(best["trial_id"])
        if math.isfinite(x[i]) and math.isfinite(y[i]):
            ax.scatter([x[i]], [y[i]], marker="*", s=250, c="red", zorder=5, label="robust choice")
    unit = "(interface RMS / no-control RMS)" if has_ratio else "(Nm)"
    ax.set_xlabel(f"worst-case {xm} {unit}")
    ax.set_ylabel("worst-case tracking_rms_max (deg)")
    ax.set_title(f"{spec.path.stem}: {len(recs)} trials x {len(spec.cases)} cases")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    p = figs / "pareto.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    obj = [worst(r["rows"], spec.objective.metric, spec.objective.goal) for r in recs]
    for s in spec.settings:
        fig, ax = plt.subplots(figsize=(5.0, 3.6))
        vals = [r["point"][s.key] for r in recs]
        cat = s.kind == "law"
        xs = [sorted(set(vals)).index(v) for v in vals] if cat else vals
        for ok, mk in ((True, "o"), (False, "x")):
            pts = [(a, b) for a, b, f in zip(xs, obj, feas) if f == ok and math.isfinite(b)]
            if pts:
                ax.scatter(*zip(*pts), marker=mk, label="feasible" if ok else "infeasible", alpha=0.75)
        if cat:
            ax.set_xticks(range(len(set(vals))), sorted(set(vals)))
        elif s.log:
            ax.set_xscale("log")
        ax.set_xlabel(s.key)
        ax.set_ylabel(f"worst-case {spec.objective.metric}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        p = figs / f"setting-{s.key.replace('/', '_')}.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    return paths


def summary(spec: SweepSpec, records: Sequence[Mapping[str, Any]], best: Mapping[str, Any] | None) -> str:
    """A few lines for the terminal."""
    n_ok = sum(1 for r in records if r["feasible"])
    lines = [f"{len(records)} trial(s) finished, {n_ok} feasible"]
    if best is not None:
        pt = ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}" for k, v in best["point"].items())
        lines.append(f"robust choice ({'feasible' if best['feasible'] else 'INFEASIBLE: ' + best['violated']}): "
                     f"worst-case {spec.objective.metric} {best['objective_worst']:.4g} with {pt}")
    return "\n".join(lines)
