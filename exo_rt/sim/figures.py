"""PNG figures from traces (matplotlib Agg), shaped after the paper's figures."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np


def _plt() -> Any:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _joint_index(robot: Any, names: Sequence[str]) -> list[int]:
    return [robot.joint_names.index(j) for j in names if j in robot.joint_names]


def tracking(results: Sequence[Any], joints: Sequence[str], path: Path) -> Path:
    """Figs. 8, 10: q vs q_d and the user's q0 for the chosen joints (deg)."""
    plt = _plt()
    idx = _joint_index(results[0].robot, joints)
    fig, axes = plt.subplots(len(idx), 1, figsize=(8, 2.6 * len(idx)), squeeze=False)
    for ax, j in zip(axes[:, 0], idx):
        tr0 = results[0].trace
        ax.plot(tr0.view("t"), np.degrees(tr0.view("q_user")[:, j]), "k--", lw=1, label="user q0")
        for r in results:
            tr = r.trace
            ax.plot(tr.view("t"), np.degrees(tr.view("q")[:, j]), lw=1, label=f"q ({r.law})")
        ax.set_ylabel(f"{results[0].robot.joint_names[j]} (deg)")
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("t (s)")
    return _save(fig, path)


def interface(results: Sequence[Any], joints: Sequence[str], path: Path) -> Path:
    """Figs. 9, 13: true interface moments of the links driven by the chosen joints."""
    plt = _plt()
    idx = _joint_index(results[0].robot, joints)
    fig, axes = plt.subplots(len(idx), 1, figsize=(8, 2.6 * len(idx)), squeeze=False)
    for ax, j in zip(axes[:, 0], idx):
        for r in results:
            ax.plot(r.trace.view("t"), r.trace.view("f_true")[:, j], lw=1, label=r.law)
        ax.set_ylabel(f"f {results[0].robot.link_names[j]} (Nm)")
        ax.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("t (s)")
    return _save(fig, path)


def actuators(results: Sequence[Any], path: Path) -> Path:
    """Figs. 7, 12: applied setpoints (N for cylinders, Nm for motors)."""
    plt = _plt()
    robot = results[0].robot
    n = robot.nv
    fig, axes = plt.subplots(n, 1, figsize=(8, 1.6 * n), squeeze=False, sharex=True)
    for i, ax in enumerate(axes[:, 0]):
        for r in results:
            ax.plot(r.trace.view("t"), r.trace.view("u_applied")[:, i], lw=0.8, label=r.law)
        a = robot.actuators[i]
        ax.set_ylabel(f"{a.name}\n({a.unit})", fontsize=7)
    axes[0, 0].legend(fontsize=6, loc="upper right")
    axes[-1, 0].set_xlabel("t (s)")
    return _save(fig, path)


def p_hat(results: Sequence[Any], path: Path) -> Path:
    """Fig. 11: the four estimates over time with the truth (dashed). The last panel is the
    identified inertia combination j_l + h_g² m_l with the value at which M̂ is singular
    (−I_torso_robot, metrics.singular_inertia_value). Axes are zoomed on the truth: a diverging
    estimate leaves the panel (its blow-up time is in metrics.json)."""
    from exo_rt.sim.metrics import singular_inertia_value
    plt = _plt()
    names = ("m_l (kg)", "j_l (kg m²)", "h_g m_l (kg m)", "h_g² m_l (kg m²)",
             "j_l + h_g² m_l (kg m²)")
    fig, axes = plt.subplots(5, 1, figsize=(8, 10), sharex=True)
    for r in results:
        tr = r.trace
        ph = tr.view("p_hat")
        if np.all(np.isnan(ph)):
            continue
        for i in range(4):
            axes[i].plot(tr.view("t"), ph[:, i], lw=1, label=r.law)
        axes[4].plot(tr.view("t"), ph[:, 1] + ph[:, 3], lw=1, label=r.law)
    tr = results[0].trace
    pt = tr.p_true[: tr.k]
    for i in range(4):
        axes[i].plot(tr.view("t"), pt[:, i], "k--", lw=1, label="truth")
        axes[i].set_ylabel(names[i], fontsize=8)
        lo, hi = float(np.min(pt[:, i])), float(np.max(pt[:, i]))
        span = max(hi - lo, 0.5 * max(abs(hi), 1.0))
        axes[i].set_ylim(lo - 0.8 * span, hi + 0.8 * span)
    js = pt[:, 1] + pt[:, 3]
    axes[4].plot(tr.view("t"), js, "k--", lw=1, label="truth")
    sing = singular_inertia_value(results[0].robot)
    lo = float(np.min(js))
    if sing is not None:
        axes[4].axhline(sing, color="r", ls=":", lw=1.2, label=f"M̂ singular ({sing:.2f})")
        lo = min(lo, sing)
    hi = float(np.max(js))
    axes[4].set_ylim(lo - 0.5 * (hi - lo + 1), hi + 0.5 * (hi - lo + 1))
    axes[4].set_ylabel(names[4], fontsize=8)
    axes[0].legend(fontsize=7, loc="upper right")
    axes[4].legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("t (s)")
    return _save(fig, path)


def cond(results: Sequence[Any], path: Path) -> Path:
    """Fig. 14 companion: cond(M̂) over time (log scale; Lu-Meng every step, LS laws every 10th;
    a non-finite value is drawn at 1e17). Dotted verticals: when that law's ĵ_l + ĥ_g² m̂_l
    crossed the singular value (M̂ indefinite from then on)."""
    from exo_rt.sim.metrics import singular_report
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3))
    for r in results:
        c = r.trace.view("cond_M_hat")
        ok = ~np.isnan(c)
        (line,) = ax.semilogy(r.trace.view("t")[ok], np.where(np.isfinite(c[ok]), c[ok], 1e17),
                              lw=1, label=r.law)
        rep = singular_report(r.trace, r.robot)
        if rep and rep["crossing_seconds"] is not None:
            ax.axvline(rep["crossing_seconds"], color=line.get_color(), ls=":", lw=1.2,
                       label=f"{r.law}: ĵ+ĥ²m̂ crosses {rep['singular_value']:.2f}")
    ax.set_ylabel("cond(M̂)")
    ax.set_xlabel("t (s)")
    ax.legend(fontsize=7)
    return _save(fig, path)


def onedof(results: Sequence[Any], path: Path) -> Path:
    """Figs. 3, 4: 1-DOF positions (user path and mass) and interface forces."""
    plt = _plt()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    tr0 = results[0].trace
    a1.plot(tr0.view("t"), 1e3 * tr0.view("q_user")[:, 0], "k--", lw=1, label="user path")
    for r in results:
        a1.plot(r.trace.view("t"), 1e3 * r.trace.view("q")[:, 0], lw=1, label=r.law)
        a2.plot(r.trace.view("t"), r.trace.view("f_true")[:, 0], lw=1, label=r.law)
    a1.set_ylabel("x (mm)")
    a2.set_ylabel("interface force (N)")
    a2.set_xlabel("t (s)")
    a1.legend(fontsize=7)
    a2.legend(fontsize=7)
    return _save(fig, path)


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    _plt().close(fig)
    return path


def render(kind: str, results: Sequence[Any], joints: Sequence[str], out_dir: Path) -> Path:
    path = Path(out_dir) / f"{kind}.png"
    if kind in ("tracking", "interface"):
        return globals()[kind](results, joints, path)
    if kind in ("actuators", "p_hat", "cond", "onedof"):
        return globals()[kind](results, path)
    raise ValueError(f"unknown figure kind {kind!r}")
