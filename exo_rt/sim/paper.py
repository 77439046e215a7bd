"""Run scenarios, write metrics.json + figures per scenario and summary.md across them."""

from __future__ import annotations

import json
import math
from pathlib import Path
import sys
import time
from typing import Any, Sequence, TextIO

from exo_rt.sim import figures, metrics
from exo_rt.sim.scenarios import Scenario, get
from exo_rt.sim.simulator import run_law


def run_scenario(scenario: Scenario | str, out_dir: Path | str, seconds: float | None = None,
                 seed: int = 0, progress: TextIO | None = sys.stderr,
                 laws: Sequence[str] | None = None, make_figures: bool = True) -> dict[str, Any]:
    """Every law of the scenario; writes out_dir/metrics.json (+ PNGs) and returns the dict."""
    sc = get(scenario) if isinstance(scenario, str) else scenario
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    chosen = list(laws) if laws is not None else list(sc.laws)
    for law in chosen:
        if law not in sc.laws:
            raise ValueError(f"scenario {sc.name!r}: law {law!r} not compared here; choose from {list(sc.laws)}")
    t_change = sc.load_changes[0][0] if sc.load_changes else None
    wall0 = time.perf_counter()
    results, runs = [], {}
    for law in chosen:
        if progress is not None:
            progress.write(f"{sc.name}: {law} ...\n")
        r = run_law(sc, law, seconds, seed, progress)
        results.append(r)
        runs[law] = metrics.compute(r.trace, r.robot, law, stopped_early=r.stopped_early,
                                    load_change_t=t_change)
        runs[law]["wall_seconds"] = r.wall_seconds
    doc = {
        "scenario": sc.name,
        "description": sc.description,
        "sim_seconds": float(sc.seconds if seconds is None else seconds),
        "wall_seconds": time.perf_counter() - wall0,
        "dt": sc.dt,
        "seed": seed,
        "runs": runs,
    }
    if make_figures:
        doc["figures"] = [figures.render(k, results, sc.plot_joints, out).name for k in sc.figures]
    (out / "metrics.json").write_text(json.dumps(doc, indent=1, allow_nan=False, default=_nan_none))
    return doc


def _nan_none(x: Any) -> Any:
    return None


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def summary_markdown(docs: Sequence[dict[str, Any]], command: str) -> str:
    """summary.md: one table per scenario, laws side by side, plus the acceptance checks."""
    lines = ["# exo-rt paper reproduction: summary", "", f"Measured with `{command}`.", ""]
    by = {d["scenario"]: d for d in docs}
    for d in docs:
        runs = d["runs"]
        laws = list(runs)
        lines += [f"## {d['scenario']}", "", d["description"], "",
                  f"sim {d['sim_seconds']} s, wall {d['wall_seconds']:.1f} s", ""]
        lines.append("| metric | " + " | ".join(laws) + " |")
        lines.append("|---|" + "---|" * len(laws))
        first = runs[laws[0]]
        lines.append("| stable | " + " | ".join(_fmt(runs[l]["stable"]) for l in laws) + " |")
        for i, link in enumerate(first["links"]):
            lines.append(f"| interface RMS {link} (Nm) | " + " | ".join(_fmt(runs[l]["interface_moment_rms"][i] if runs[l]["interface_moment_rms"] else None) for l in laws) + " |")
        for i, j in enumerate(first["joints"]):
            lines.append(f"| tracking RMS {j} (deg) | " + " | ".join(_fmt(runs[l]["tracking_rms_deg"][i] if runs[l]["tracking_rms_deg"] else None) for l in laws) + " |")
        if first.get("identified") is not None:
            combos = sorted({c["combination"] for l in laws for c in runs[l].get("identified") or []})
            for c in combos:
                cells = []
                for l in laws:
                    hit = [x for x in runs[l].get("identified") or [] if x["combination"] == c]
                    cells.append(f"{_fmt(hit[0]['estimate'])} (truth {_fmt(hit[0]['truth'])}, {_fmt(100 * hit[0]['rel_error'] if hit[0]['rel_error'] is not None else None, 2)} %)" if hit else "—")
                lines.append(f"| {c} | " + " | ".join(cells) + " |")
        lines.append("| cond(M̂) max | " + " | ".join(_fmt((runs[l]["cond_M_hat"] or {}).get("max")) for l in laws) + " |")
        lines.append("| blow-up at (s) | " + " | ".join(_fmt(runs[l]["blow_up_seconds"]) for l in laws) + " |")
        if any("reconverge_seconds" in runs[l] for l in laws):
            lines.append("| reconverge (s) | " + " | ".join(_fmt(runs[l].get("reconverge_seconds")) for l in laws) + " |")
        lines.append("")
    lines += ["## Acceptance checks (measured)", ""] + [f"- {c}" for c in acceptance(by)] + [""]
    return "\n".join(lines)


def _ident_text(ident: list[dict[str, Any]]) -> str:
    parts = []
    for x in ident:
        rel = None if x["rel_error"] is None else 100 * x["rel_error"]
        parts.append(f"{x['combination']}: {_fmt(rel, 2)} %")
    return ", ".join(parts)


def acceptance(by: dict[str, dict[str, Any]]) -> list[str]:
    """Plain-language pass/fail lines for the issue's "must be true" items that were run."""
    out = []
    d = by.get("paper-1dof")
    if d:
        p, c = d["runs"]["proposed"], d["runs"]["common"]
        verdict = "agrees with" if p["interface_moment_rms"][0] < c["interface_moment_rms"][0] else "DISAGREES with"
        out.append(f"paper-1dof: interface force RMS proposed {p['interface_moment_rms'][0]:.4g} N vs common "
                   f"{c['interface_moment_rms'][0]:.4g} N (peak {p['interface_moment_peak'][0]:.4g} vs "
                   f"{c['interface_moment_peak'][0]:.4g}) — {verdict} the paper's claim (proposed needs less).")
    a, nc = by.get("exo7-adaptive"), by.get("exo7-no-control")
    if a and "ls_safeguarded" in a["runs"]:
        r = a["runs"]["ls_safeguarded"]
        ok_id = all(x["rel_error"] is not None and x["rel_error"] <= 0.05 for x in r["identified"])
        out.append(f"exo7-adaptive ls_safeguarded: stable {r['stable']}; identified within 5 %: {ok_id} "
                   f"({_ident_text(r['identified'])}); "
                   f"tracking RMS max {max(r['tracking_rms_deg']):.3g} deg (≤ 0.5: {max(r['tracking_rms_deg']) <= 0.5})")
        if nc:
            ratio = [x / y if y > 0 else math.inf for x, y in zip(r["interface_moment_rms"], nc["runs"]["no_control"]["interface_moment_rms"])]
            out.append(f"exo7-adaptive interface RMS / no-control per link: {[round(x, 3) for x in ratio]} (all ≤ 0.10: {all(x <= 0.10 for x in ratio)})")
    s = by.get("exo7-singular")
    if s:
        cells = ", ".join(f"{l}: stable {r['stable']}, blow-up {_fmt(r['blow_up_seconds'])} s, cond max {_fmt((r['cond_M_hat'] or {}).get('max'))}" for l, r in s["runs"].items())
        out.append(f"exo7-singular: {cells}")
    lc = by.get("exo7-load-change")
    if lc:
        cells = ", ".join(f"{l}: reconverge {_fmt(r.get('reconverge_seconds'))} s" for l, r in lc["runs"].items())
        out.append(f"exo7-load-change (≤ 3 s required for ls_safeguarded): {cells}")
    return out


def run_all(out_dir: Path | str, seconds: float | None = None, seed: int = 0,
            progress: TextIO | None = sys.stderr, scenario_names: Sequence[str] | None = None,
            command: str = "exo-rt paper") -> list[dict[str, Any]]:
    out = Path(out_dir)
    from exo_rt.scenario_data import paper_names
    docs = [run_scenario(n, out / n, seconds, seed, progress) for n in (scenario_names or paper_names())]
    (out / "summary.md").write_text(summary_markdown(docs, command))
    return docs
