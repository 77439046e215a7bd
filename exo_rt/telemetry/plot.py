"""PNG figures from an MCAP recording: tracking, interface moments, p̂, loop timing."""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: no display on the bench or in CI
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .recorder import read_arrays, read_info  # noqa: E402

PARAM_NAMES = ("m_l", "j_l", "h_g m_l", "h_g² m_l")


def _names(info: list[dict], device: str, field: str, n: int, prefix: str) -> list[str]:
    for i in info:
        if i.get("device_id") == device:
            names = i.get("layout", {}).get(field)
            if names and len(names) == n:
                return list(names)
    return [f"{prefix}{k}" for k in range(n)]


def _grid(n: int) -> tuple[plt.Figure, np.ndarray]:
    cols = 2 if n > 1 else 1
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(6 * cols, 2.2 * rows + 0.6), squeeze=False,
                             sharex=True)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return fig, axes


def plot_tracking(state: np.ndarray, names: list[str], out: Path) -> Path:
    t = state["t"] - state["t"][0]
    n = state["q"].shape[1]
    fig, axes = _grid(n)
    for j in range(n):
        ax = axes.flat[j]
        ax.plot(t, np.degrees(state["q"][:, j]), label="q")
        ax.plot(t, np.degrees(state["q_d"][:, j]), "--", label="q_d")
        ax.set_ylabel(f"{names[j]} (deg)")
        ax.grid(alpha=0.3)
    axes.flat[0].legend(loc="upper right")
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.suptitle("joint tracking: q vs q_d")
    return _save(fig, out / "tracking.png")


def plot_moments(state: np.ndarray, names: list[str], out: Path) -> Path:
    t = state["t"] - state["t"][0]
    fig, ax = plt.subplots(figsize=(9, 4))
    for k in range(state["f"].shape[1]):
        ax.plot(t, state["f"][:, k], label=names[k])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("f (Nm)")
    ax.set_title("interface moments f (user on robot links)")
    ax.legend(ncol=4, fontsize="small")
    ax.grid(alpha=0.3)
    return _save(fig, out / "moments.png")


def plot_adapt(adapt: np.ndarray, out: Path) -> Path:
    t = adapt["t"] - adapt["t"][0]
    n = adapt["p_hat"].shape[1]
    fig, axes = _grid(n)
    for i in range(n):
        ax = axes.flat[i]
        ax.plot(t, adapt["p_hat"][:, i], label="p̂")
        truth = adapt["p_true"][:, i]
        if np.isfinite(truth).any():
            ax.plot(t, truth, "k--", label="true")
        ax.set_ylabel(PARAM_NAMES[i] if i < len(PARAM_NAMES) else f"p{i}")
        ax.grid(alpha=0.3)
    axes.flat[0].legend(loc="lower right")
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.suptitle("load parameter estimate p̂")
    return _save(fig, out / "adapt.png")


def plot_timing(timing: np.ndarray, out: Path) -> Path:
    t = timing["t"] - timing["t"][0]
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    a1.plot(t, timing["period"] * 1e3, label="period")
    a1.plot(t, timing["compute"] * 1e3, label="compute")
    a1.plot(t, timing["jitter"] * 1e3, label="jitter")
    a1.set_ylabel("ms")
    a1.legend()
    a1.grid(alpha=0.3)
    a2.step(t, timing["overruns"], where="post")
    a2.set_ylabel("overruns (total)")
    a2.set_xlabel("t (s)")
    a2.grid(alpha=0.3)
    fig.suptitle("loop timing")
    return _save(fig, out / "timing.png")


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_recording(path: str | Path, out: str | Path | None = None,
                   device: str | None = None) -> list[Path]:
    """Write every figure the recording has data for; returns the PNG paths."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"recording {str(path)!r} does not exist")
    out_dir = Path(out) if out else path.with_suffix("")
    out_dir.mkdir(parents=True, exist_ok=True)
    device, arrays = read_arrays(path, device)
    info = read_info(path)
    written = []
    if len(arrays.get("state", ())) > 0:
        st = arrays["state"]
        written.append(plot_tracking(st, _names(info, device, "joint_names", st["q"].shape[1], "j"),
                                     out_dir))
        written.append(plot_moments(st, _names(info, device, "link_names", st["f"].shape[1], "l"),
                                    out_dir))
    if len(arrays.get("adapt", ())) > 0:
        written.append(plot_adapt(arrays["adapt"], out_dir))
    if len(arrays.get("timing", ())) > 0:
        written.append(plot_timing(arrays["timing"], out_dir))
    if not written:
        raise ValueError(f"{path}: no state, adapt or timing samples for device {device!r}")
    return written


def run_plot(args: argparse.Namespace) -> int:
    for p in plot_recording(args.recording, args.out, args.device):
        print(p)
    return 0

