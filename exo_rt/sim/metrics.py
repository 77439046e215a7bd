"""metrics.json content of one run: a pure function of the trace and the robot.

Definitions (all RMS/peaks over t ≥ `settle_seconds`, default 1 s, so the start transient of the
warm start does not dominate; the whole run is plotted):
- tracking: e = q − q_d, eq. 9's error (deg); user_deviation: q − q0 (true user motion, deg);
- interface moments: the TRUE cuff moments f (plant truth), Nm per link (for exo7 link i is the
  segment driven by joint i, so "per joint");
- actuator_peak: peak |delivered output| per actuator (N or Nm) and the desired peak;
- identified: the combinations c·p pinned down by the run: RREF basis of the range of
  Σ Wᵀ W (W from the measured state q, q̇_est, q̈_est, every 10th step), evaluated at p̂(end)
  and at the true p(end) (anthropometry-and-gait.md, "Identifiability");
- cond_M_hat: min/max of cond(M(q, p̂)) (sampled; Lu-Meng every step);
- stable: everything finite, q within the joint range ± 0.1 rad, desired setpoints within
  2 × the actuator limits, and the run not stopped early;
- singular (robots whose load joint turns about a fixed axis, e.g. exo7; None otherwise, e.g.
  hk4's shank load): M(q, p) depends on p only through
  ĵ_l + ĥ_g² m̂_l on the load joint's diagonal, M(p) = M(0) + (j_l + h_g² m_l) e eᵀ, so
  det M̂ = det M(q, 0) (1 + (ĵ_l + ĥ_g² m̂_l) [M(q, 0)⁻¹]_ee) and M̂ is singular exactly where that
  estimate reaches −I_load = −1/[M(q, 0)⁻¹]_ee (exo7: −0.55 kg m², the robot torso's own inertia
  about the hip axis). Reported: the value −I_load, the first time the estimate is at or below
  it (M̂ indefinite from then on; the 1 kHz samples step across det M̂ = 0, so cond(M̂) at the
  crossing sample itself stays moderate) and the first time sampled cond(M̂) ≥ COND_SINGULAR;
- tracking_unit: "deg" for revolute joints (tracking_*_deg in degrees); for the 1-DOF prismatic
  model the same fields hold millimetres and tracking_unit says "mm";
- reconverge_seconds (load change at t_c): time after t_c until every identified combination is
  within 5 % of the new truth and stays there to the end (null if it never does).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from exo_rt.control.adaptation import rref  # the excitation monitor's own reduction
from exo_rt.sim.trace import Trace

PARAM_NAMES = ("m_l", "j_l", "h_g m_l", "h_g^2 m_l")
RANGE_MARGIN_RAD = 0.1
EFFORT_FACTOR = 2.0
RECONVERGE_TOL = 0.05
COND_SINGULAR = 1e6


def identified_basis(trace: Trace, robot: Any, every: int = 10, rtol: float = 1e-6) -> np.ndarray:
    """Rows c with c·p identified by the run's excitation (module docstring)."""
    n_p = robot.n_load_params
    if n_p == 0 or trace.k == 0:
        return np.zeros((0, n_p))
    data = robot.create_data()
    info = np.zeros((n_p, n_p))
    for k in range(0, trace.k, every):
        q, v, a = trace.q[k], trace.v[k], trace.a_est[k]
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v)) and np.all(np.isfinite(a))):
            continue
        W, _ = robot.load_regressor(data, q, v, a)
        info += W.T @ W
    _, sv, vt = np.linalg.svd(info)
    if sv[0] <= 0:
        return np.zeros((0, n_p))
    rank = int(np.sum(sv > rtol * sv[0]))
    return np.round(rref(vt[:rank]), 6)


def combination_name(row: np.ndarray, names: Sequence[str] = PARAM_NAMES) -> str:
    parts = []
    for c, nm in zip(row, names):
        if abs(c) < 1e-6:
            continue
        txt = nm if abs(abs(c) - 1) < 1e-6 else f"{abs(c):.4g} {nm}"
        parts.append(("- " if c < 0 else ("+ " if parts else "")) + txt)
    return " ".join(parts) or "0"


def _rms(x: np.ndarray) -> list[float]:
    return [float(v) for v in np.sqrt(np.mean(x * x, axis=0))] if len(x) else []


def _peak(x: np.ndarray) -> list[float]:
    return [float(v) for v in np.max(np.abs(x), axis=0)] if len(x) else []


def _finite_list(x: np.ndarray) -> list[float | None]:
    return [float(v) if math.isfinite(v) else None for v in np.asarray(x, dtype=float)]


def reconverge_seconds(trace: Trace, basis: np.ndarray, t_change: float,
                       tol: float = RECONVERGE_TOL) -> float | None:
    """Time after t_change until all identified combinations stay within tol of the truth."""
    k0 = int(np.searchsorted(trace.view("t"), t_change + 1e-12))
    if k0 >= trace.k or basis.shape[0] == 0:
        return None
    est = trace.p_hat[k0:trace.k] @ basis.T
    tru = trace.p_true[k0:trace.k] @ basis.T
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.abs(est - tru) / np.maximum(np.abs(tru), 1e-9)
    ok = np.all(np.isfinite(rel) & (rel <= tol), axis=1)
    if not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    last_bad = trace.t[k0 + bad[-1]] if bad.size else t_change
    return float(last_bad - t_change)


def compute(trace: Trace, robot: Any, law_name: str, *, stopped_early: bool = False,
            settle_seconds: float = 1.0, load_change_t: float | None = None) -> dict[str, Any]:
    """The metrics.json entry of one law (module docstring)."""
    t = trace.view("t")
    k0 = int(np.searchsorted(t, settle_seconds)) if t.size and t[-1] > settle_seconds else 0
    sl = slice(k0, trace.k)
    q, e = trace.view("q"), trace.view("e")
    acts = robot.actuators
    limits = np.array([a.limit for a in acts])
    finite = bool(np.all(np.isfinite(q)) and np.all(np.isfinite(trace.view("u_desired")))
                  and np.all(np.isfinite(trace.view("f_true"))))
    p_hat = trace.view("p_hat")
    if robot.n_load_params and not np.all(np.isnan(p_hat)):
        finite = finite and bool(np.all(np.isfinite(p_hat)))
    jl = robot.joint_limits
    in_range = bool(np.all(q >= jl[:, 0] - RANGE_MARGIN_RAD) and np.all(q <= jl[:, 1] + RANGE_MARGIN_RAD))
    u_d = trace.view("u_desired")
    with np.errstate(invalid="ignore"):
        bounded_effort = bool(np.all(np.abs(u_d) <= EFFORT_FACTOR * limits))
    stable = finite and in_range and bounded_effort and not stopped_early
    deliv = trace.view("tau_act")
    from exo_rt.model.actuators import moment_arms
    out = np.zeros(len(acts))
    peaks_out = np.zeros(len(acts))
    for k in range(0, trace.k, 10):
        if np.all(np.isfinite(q[k])):
            moment_arms(acts, q[k], out)
            with np.errstate(invalid="ignore", divide="ignore"):
                peaks_out = np.fmax(peaks_out, np.abs(deliv[k] / out))
    prismatic = _prismatic(robot)
    unit, scale = ("mm", 1e3) if prismatic else ("deg", 180.0 / math.pi)
    res: dict[str, Any] = {
        "law": law_name,
        "stable": stable,
        "stopped_early": bool(stopped_early),
        "seconds_simulated": float(t[-1]) if t.size else 0.0,
        "settle_seconds": float(settle_seconds),
        "joints": list(robot.joint_names),
        "links": list(robot.link_names),
        "interface_moment_rms": _rms(trace.f_true[sl]),
        "interface_moment_peak": _peak(trace.f_true[sl]),
        "tracking_unit": unit,
        "tracking_rms_deg": _rms(scale * e[sl]),
        "tracking_peak_deg": _peak(scale * e[sl]),
        "user_deviation_rms_deg": _rms(scale * (q[sl] - trace.q_user[sl])),
        "actuators": [a.name for a in acts],
        "actuator_units": [a.unit for a in acts],
        "actuator_peak": [float(v) for v in peaks_out],
        "actuator_desired_peak": _finite_list(np.max(np.abs(np.nan_to_num(u_d, nan=np.inf)), axis=0)) if u_d.size else [],
        "limited_fraction": float(np.mean(trace.view("limited"))) if trace.k else 0.0,
    }
    if robot.n_load_params:
        basis = identified_basis(trace, robot)
        pf = p_hat[-1] if p_hat.size else np.full(robot.n_load_params, np.nan)
        pt = trace.p_true[trace.k - 1]
        ident = []
        for row in basis:
            est, tru = float(row @ pf), float(row @ pt)
            rel = abs(est - tru) / abs(tru) if tru != 0 and math.isfinite(est) else None
            ident.append({"combination": combination_name(row), "estimate": est if math.isfinite(est) else None,
                          "truth": tru, "rel_error": rel})
        res["p_hat_final"] = _finite_list(pf)
        res["p_true"] = [float(v) for v in pt]
        res["identified"] = ident
        if load_change_t is not None:
            res["reconverge_seconds"] = reconverge_seconds(trace, basis, load_change_t)
    else:
        res["p_hat_final"], res["p_true"], res["identified"] = None, None, []
    cond = trace.view("cond_M_hat")
    good = cond[~np.isnan(cond)]
    res["cond_M_hat"] = ({"min": float(np.min(good)), "max": float(np.max(good)) if np.all(np.isfinite(good)) else None}
                         if good.size else None)
    res["blow_up_seconds"] = _blow_up_time(trace, limits, jl) if not stable else None
    res["singular"] = singular_report(trace, robot)
    return res


def _prismatic(robot: Any) -> bool:
    """True when every joint is prismatic (the section 2.2 mass: metres, not radians)."""
    try:
        return all(robot.model.joints[i].shortname().startswith("JointModelP")
                   for i in range(1, robot.model.njoints))
    except Exception:  # a model without Pinocchio joints: treat as revolute
        return False


def singular_inertia_value(robot: Any, q: np.ndarray | None = None) -> float | None:
    """−I_load = −1/[M(q, 0)⁻¹]_ee: the value of ĵ_l + ĥ_g² m̂_l at which M̂ is singular
    (module docstring). None for robots without a load joint."""
    lj = getattr(robot, "load_joint_id", None)
    if robot.n_load_params != 4 or lj is None:
        return None
    if robot.model.parents[lj] != 0:
        # The load's joint moves (e.g. hk4's shank load): M(q, p) then depends on m_l and
        # h_g m_l too, and no single value of ĵ_l + ĥ_g² m̂_l marks where M̂ turns singular.
        return None
    data = robot.create_data()
    q = np.zeros(robot.nv) if q is None else q
    M0 = np.array(robot.mass_matrix(data, q, None))
    iv = robot.model.joints[lj].idx_v
    return float(-1.0 / np.linalg.inv(M0)[iv, iv])


def singular_report(trace: Trace, robot: Any) -> dict[str, Any] | None:
    """Where p̂ makes M̂ singular and when sampled cond(M̂) exceeds COND_SINGULAR."""
    value = singular_inertia_value(robot)
    if value is None or trace.k == 0:
        return None
    ph = trace.view("p_hat")
    js = ph[:, 1] + ph[:, 3]
    t = trace.view("t")
    with np.errstate(invalid="ignore"):
        below = np.flatnonzero(js <= value)
        c = trace.view("cond_M_hat")
        big = np.flatnonzero(~np.isnan(c) & ~(c < COND_SINGULAR))
    return {"combination": "j_l + h_g^2 m_l", "singular_value": value,
            "min_estimate": float(np.nanmin(js)) if np.any(np.isfinite(js)) else None,
            "crossing_seconds": float(t[below[0]]) if below.size else None,
            "cond_threshold": COND_SINGULAR,
            "cond_above_seconds": float(t[big[0]]) if big.size else None}


def _blow_up_time(trace: Trace, limits: np.ndarray, jl: np.ndarray) -> float | None:
    """First time the run broke one of the `stable` conditions: desired setpoints or p̂
    non-finite, a desired setpoint beyond EFFORT_FACTOR × its limit, or q outside the joint
    range ± RANGE_MARGIN_RAD; else the end of the (stopped) run."""
    u_d, q = trace.view("u_desired"), trace.view("q")
    with np.errstate(invalid="ignore"):
        bad = ~np.all(np.isfinite(u_d) & (np.abs(u_d) <= EFFORT_FACTOR * limits), axis=1)
        bad |= ~np.all((q >= jl[:, 0] - RANGE_MARGIN_RAD) & (q <= jl[:, 1] + RANGE_MARGIN_RAD), axis=1)
    if trace.n_p:
        ph = trace.view("p_hat")
        bad |= ~np.all(np.isfinite(ph) | np.isnan(ph).all(axis=1, keepdims=True), axis=1)
    idx = np.flatnonzero(bad)
    if idx.size:
        return float(trace.t[idx[0]])
    return float(trace.t[trace.k - 1]) if trace.k else None
