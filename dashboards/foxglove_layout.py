"""The Foxglove layout for an exo7 device, built with the SDK's `foxglove.layouts` types.

Generating the JSON (instead of hand-editing it) keeps it valid for the SDK's layout format and
lets a test check that every message path names a topic the bridge publishes and a field of its
JSON schema. `python -m dashboards.foxglove_layout --device ID --out FILE` writes one for another
device id (Foxglove topics carry the id); the shipped dashboards/layouts/exo7.json is for `exo7`,
the daemon's default.
"""

from __future__ import annotations

import argparse
import json
import sys
from importlib import resources
from pathlib import Path

import foxglove.layouts as fl

from exo_rt.telemetry.schema import check_device_id

from .foxglove_bridge import topic_for

SHIPPED = Path(str(resources.files("dashboards") / "layouts" / "exo7.json"))  # package data
EXO7_JOINTS = ("torso", "hip_l", "knee_l", "ankle_l", "hip_r", "knee_r", "ankle_r")
EXO7_LINKS = ("torso", "thigh_l", "shank_l", "foot_l", "thigh_r", "shank_r", "foot_r")
PARAMS = ("m_l", "j_l", "h_g m_l", "h_g^2 m_l")
TRACKED = (1, 2, 3)  # left hip, knee, ankle: the right leg mirrors them half a cycle later


def _series(path: str, label: str, style: str = "solid") -> fl.PlotSeries:
    return fl.PlotSeries(value=path, label=label, line_style=style)  # type: ignore[arg-type]


def _plot(title: str, series: list[fl.PlotSeries], y_label: str) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=series, show_legend=True, y_axis_label=y_label, x_axis_val="timestamp",
        following_view_width=10.0))


def build_layout(device: str = "exo7") -> fl.Layout:
    state, adapt = topic_for(device, "state"), topic_for(device, "adapt")
    timing, health = topic_for(device, "timing"), topic_for(device, "health")
    tracking: list[fl.PlotSeries] = []
    for j in TRACKED:
        tracking.append(_series(f"{state}.q[{j}]", f"{EXO7_JOINTS[j]} q"))
        tracking.append(_series(f"{state}.q_d[{j}]", f"{EXO7_JOINTS[j]} q_d", "dashed"))
    moments = [_series(f"{state}.f[{i}]", name) for i, name in enumerate(EXO7_LINKS)]
    params = [_series(f"{adapt}.p_hat[{i}]", f"p̂ {name}") for i, name in enumerate(PARAMS)]
    params += [_series(f"{adapt}.p_true[{i}]", f"true {name}", "dashed")
               for i, name in enumerate(PARAMS)]
    loop = [_series(f"{timing}.{k}", k) for k in ("period", "compute", "jitter")]

    def row(*panels: fl.BasePanel) -> fl.SplitItem:
        return fl.SplitItem(content=fl.SplitContainer(
            direction="row", items=[fl.SplitItem(content=p) for p in panels]))

    return fl.Layout(content=fl.SplitContainer(direction="column", items=[
        row(_plot("joint tracking q vs q_d (rad)", tracking, "rad"),
            _plot("interface moments f (Nm)", moments, "Nm")),
        row(_plot("load parameters p̂ vs truth", params, "SI"),
            _plot("loop timing (s)", loop, "s")),
        row(fl.RawMessagesPanel(title="health", config=fl.RawMessagesConfig(topic_path=health))),
    ]))


def layout_json(device: str = "exo7") -> str:
    """Indented, so the shipped file diffs readably."""
    return json.dumps(json.loads(build_layout(device).to_json()), indent=2, ensure_ascii=False) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m dashboards.foxglove_layout",
                                description="write the Foxglove layout for one exo7 device")
    p.add_argument("--device", default="exo7")
    p.add_argument("--out", type=Path, default=SHIPPED)
    args = p.parse_args(argv)
    try:
        check_device_id(args.device)
    except ValueError as exc:
        p.error(str(exc))
    args.out.write_text(layout_json(args.device), encoding="utf-8")
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
