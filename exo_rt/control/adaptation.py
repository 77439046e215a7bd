"""Least-squares adaptation of the load parameters (eq. 27) with the filter of eqs. 34, 35,
in the paper's form or with the project's safeguards, plus an excitation monitor.

Discretisation (both modes) in information form, P = H⁻¹:

    P_{k+1} = P_k + dt W_fᵀ W_f  [− β dt (P_k − P0) when safeguarded]
    H_{k+1} = P_{k+1}⁻¹ (symmetrised)
    p̂_{k+1} = p̂_k − dt H_{k+1} W_fᵀ ε_f

With ε = W p̃ this gives P_{k+1} p̃_{k+1} = P_k p̃_k (recursive least squares), hence
V = p̃ᵀ H⁻¹ p̃ (eq. 28) is non-increasing step by step, mirroring V̇ = −εᵀε (eqs. 29-31), and H
stays symmetric positive definite because P only gains positive semidefinite terms.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Literal, Sequence

import numpy as np

from exo_rt.control.filters import FilterParams, RegressorFilter
from exo_rt.control.types import FloatArray, fast_dot as _dot


LOAD_PARAM_NAMES: tuple[str, ...] = ("m_l", "j_l", "h_g m_l", "h_g^2 m_l")


@dataclass(frozen=True)
class AdaptationSettings:
    """Settings of eq. 27 (defaults: the paper's eq. 37 and section 4 values).

    mode "paper": eq. 27 unchanged. mode "safeguarded" adds
      - bounded forgetting toward the initial information, dP/dt = WᵀW − β (P − P0), P0 = H0⁻¹.
        Chosen over resetting because it is continuous, keeps H ≤ H0 (no wind-up in directions
        the motion never excites, e.g. m_l with a fixed hip axis) and keeps
        H ≥ (P0 + sup|W|²/β)⁻¹ (learning never stops, so a load picked up later is tracked with
        a memory of about 1/β seconds). With P ≥ P0 it still gives V̇ = −εᵀε − β p̃ᵀ(P−P0)p̃ ≤ 0.
      - projection of p̂ onto physically consistent loads (see `project_physical`); with
        projection_metric "covariance" (default) the j_l ≥ 0 bound is enforced first in the metric
        of P = H⁻¹, p̂ ← p̂ − H e_j ĵ_l / H_jj, then the cone part as before. That is the
        projection under which V = p̃ᵀ P p̃ cannot grow (p lies in the set) and it moves p̂ along
        the directions the data does not pin down: j_l and h_g² m_l only enter exo7 as their sum,
        so the Euclidean clip of j_l (the "euclidean" option) raised j_l + h_g² m_l every step
        when 50 kg → 20 kg drove ĵ_l below 0 (measured: ĵ_l pinned at 0 from 0.5 s after the
        change, reconverge_seconds 5.09 s → 3.43 s with the covariance metric, docs/tuning.md),
      - freeze-and-revert on non-finite ε, W, p̂ or H (counted in `frozen_count`).
      - covariance reset on a detected change (reset_ratio > 0): when the fast average of |ε_f|²
        (time constant reset_fast_s) exceeds reset_ratio × its slow average (reset_slow_s) plus
        reset_floor, P is reset to P0 (H = H0), at most once per reset_holdoff_s and not in the
        first reset_holdoff_s. Forgetting alone trades memory against wander: the small forgetting
        that keeps a 20 kg estimate within a few percent re-learns a new load in ~8 s, the large
        one that re-learns in 2 s wanders by ±5 % (measured, docs/tuning.md). The reset gives
        both: H0's fast convergence when the load changes, long memory while it does not.
        Default reset_ratio = 10 (β = 2/s): exo7-load-change resets once, at 6.20 s, and
        reconverges in 2.02 s (2.55 s without the reset); exo7-adaptive never resets. Also
        measured and not adopted: clearing the eq. 34 filter at the reset (the transition data
        it holds is not what limits: 2.09 s, slower in the first second), β = 1/s with the
        reset (4.0 s, measured with the undelayed applied-torque ε).
    filter_form: eq. 34 filters ε and W and pairs them as if p̃ were constant; while p̂ moves
      (H0 = 200 makes it move fast) a/Λ(D)[W p̃] ≠ (a/Λ(D)[W]) p̃ and the estimate drifts (measured
      on exo7: h_g m_l → 26 instead of 16). "swapped" (default, both modes) filters the
      p̂-free signal u = ε − W p̂ = −W p instead and forms ε_f = W_f p̂ + u_f = W_f (p̂ − p) with
      the current p̂ (the usual filtered prediction error); identical to eq. 34 when p̂ is
      constant. "eq34" keeps the literal form.
    k_c: correction gain of F_c = −K_c e (NOTES.md sign), used by the law, not here.
    eps_form: how the law forms ε (AdaptiveLaw docstring), used by the law, not here. "eq18":
      the paper's ε = M̂(ë + C_n ė + K_n e) + K_c e; "applied": ε = M̂ q̈ + ĥ − τ_applied − B f
      with the torque that acted; "auto" (default): "applied" in mode "safeguarded", "eq18" in
      mode "paper" (the paper's law unchanged).
    """

    mode: Literal["paper", "safeguarded"] = "paper"
    H0: float | Sequence[float] = 200.0
    p_hat0: tuple[float, ...] = (60.0, 0.6, 10.0, 5.1)
    k_c: float = 50.0
    eps_form: Literal["auto", "eq18", "applied"] = "auto"
    filter: FilterParams | None = field(default_factory=FilterParams)
    filter_form: Literal["swapped", "eq34"] = "swapped"
    forgetting: float = 2.0
    project: bool = True
    excitation_forgetting: float = 0.0
    reset_ratio: float = 10.0
    reset_fast_s: float = 0.1
    reset_slow_s: float = 3.0
    reset_holdoff_s: float = 2.0
    reset_floor: float = 1e-4
    projection_metric: Literal["covariance", "euclidean"] = "covariance"
    rank_rtol: float = 1e-6
    p_bound: float = 1e4
    eps_bound: float = 1e6
    param_names: tuple[str, ...] = LOAD_PARAM_NAMES

    def __post_init__(self) -> None:
        w = "AdaptationSettings"
        if self.filter_form not in ("swapped", "eq34"):
            raise ValueError(f"{w}.filter_form: must be 'swapped' or 'eq34', got {self.filter_form!r}")
        if self.eps_form not in ("auto", "eq18", "applied"):
            raise ValueError(f"{w}.eps_form: must be 'auto', 'eq18' or 'applied', "
                             f"got {self.eps_form!r}")
        if self.projection_metric not in ("covariance", "euclidean"):
            raise ValueError(f"{w}.projection_metric: must be 'covariance' or 'euclidean', "
                             f"got {self.projection_metric!r}")
        if self.mode not in ("paper", "safeguarded"):
            raise ValueError(f"{w}.mode: must be 'paper' or 'safeguarded', got {self.mode!r}")
        for name in ("k_c", "forgetting", "excitation_forgetting", "reset_ratio", "reset_floor"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val >= 0):
                raise ValueError(f"{w}.{name}: must be finite and >= 0, got {val!r}")
        for name in ("rank_rtol", "p_bound", "eps_bound"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val > 0):
                raise ValueError(f"{w}.{name}: must be finite and > 0, got {val!r}")
        if not np.all(np.isfinite(self.p_hat0)):
            raise ValueError(f"{w}.p_hat0: must be finite, got {self.p_hat0}")
        if len(self.param_names) != len(self.p_hat0):
            raise ValueError(f"{w}.param_names: {len(self.param_names)} names for "
                             f"{len(self.p_hat0)} parameters in p_hat0")

    def resolved_eps_form(self) -> str:
        """"eq18" or "applied" ("auto": applied when safeguarded, eq. 18 in the paper's mode)."""
        if self.eps_form != "auto":
            return self.eps_form
        return "applied" if self.mode == "safeguarded" else "eq18"

    def h0_matrix(self) -> FloatArray:
        n_p = len(self.p_hat0)
        h0 = np.asarray(self.H0, dtype=np.float64)
        if h0.ndim == 0:
            h0 = np.eye(n_p) * float(h0)
        elif h0.shape == (n_p,):
            h0 = np.diag(h0)
        elif h0.shape != (n_p, n_p):
            raise ValueError(f"AdaptationSettings.H0: must be a scalar, ({n_p},) or ({n_p},{n_p}), "
                             f"got shape {h0.shape}")
        if not np.allclose(h0, h0.T) or np.any(np.linalg.eigvalsh(0.5 * (h0 + h0.T)) <= 0):
            raise ValueError("AdaptationSettings.H0: must be symmetric positive definite")
        return h0.copy()


def project_physical(p: FloatArray) -> bool:
    """Project p = [m_l, j_l, h_g m_l, h_g² m_l] in place onto physically consistent loads.

    The set is {j_l ≥ 0} × {m_l ≥ 0, s ≥ 0, m_l·s ≥ c²} (c = h_g m_l, s = h_g² m_l). The second
    factor is a second-order cone in the coordinates T = (m+s)/√2, X = (m−s)/√2, y = √2 c
    (m s − c² = (T² − X² − y²)/2), so the projection is the closed-form cone projection in the
    metric dm² + 2 dc² + ds²; j_l is clipped at 0. Returns True if p was changed.
    """
    changed = False
    # Python floats: the same IEEE arithmetic as numpy scalars, without their overhead.
    m, j, c, s = p.tolist() if isinstance(p, np.ndarray) else (p[0], p[1], p[2], p[3])
    if j < 0.0:
        p[1] = 0.0
        changed = True
    t = (m + s) * 0.7071067811865476
    x = (m - s) * 0.7071067811865476
    y = c * 1.4142135623730951
    r = math.hypot(x, y)
    # Points the projection itself put on the boundary differ from it by rounding only.
    if r <= t + 1e-12 * max(1.0, abs(t)):
        return changed
    if r <= -t:
        p[0] = p[2] = p[3] = 0.0
        return True
    alpha = 0.5 * (t + r)
    x *= alpha / r
    y *= alpha / r
    p[0] = (alpha + x) * 0.7071067811865476
    p[3] = (alpha - x) * 0.7071067811865476
    p[2] = y * 0.7071067811865476
    return True


def is_physical(p: FloatArray, tol: float = 1e-9) -> bool:
    """m_l ≥ 0, j_l ≥ 0, h_g² m_l ≥ 0, m_l·(h_g² m_l) ≥ (h_g m_l)² (to a relative tolerance)."""
    m, j, c, s = (float(v) for v in p)
    scale = max(1.0, abs(m * s), c * c)
    return m >= -tol and j >= -tol and s >= -tol and m * s - c * c >= -tol * scale


_add_reduce = np.add.reduce
# The gufunc behind np.linalg.inv, minus its ~2.5 us of Python checks and errstate set-up.
_raw_inv = getattr(getattr(np.linalg, "_umath_linalg", None), "inv", None)


def _inv(P: FloatArray, P_flat: FloatArray | None = None) -> FloatArray:
    """np.linalg.inv(P) (a new array), bit for bit. The raw gufunc only runs on a finite P and
    only its finite results are kept; anything else goes through np.linalg.inv, so a singular or
    non-finite P behaves exactly as before (LinAlgError or the same NaN matrix). P_flat: an
    optional 1-D view of P (its entries summed as Python floats, cheaper for a 4x4)."""
    if _raw_inv is not None and _finite_sum(P if P_flat is None else P_flat):
        res = _raw_inv(P)  # float64 in, so numpy picks the d->d loop
        if _finite_sum(res.ravel()):
            return res
    return np.linalg.inv(P)


def _finite_sum(a: FloatArray) -> bool:
    """Is the sum of the entries finite (NaN/inf propagate)? For a small 1-D array the Python
    sum of its floats is the cheapest form (the same sum, in another order)."""
    if a.ndim == 1 and a.size <= 32:
        return math.isfinite(sum(a.tolist()))
    return math.isfinite(_add_reduce(a, axis=None))


def _symmetrise(A: FloatArray, A_T: FloatArray, tmp: FloatArray) -> None:
    """A ← (A + Aᵀ)/2 with the same rounding as `A += A.T; A *= 0.5`, without numpy's
    overlap copy (A_T is a view of A)."""
    np.add(A, A_T, out=tmp)
    np.multiply(tmp, 0.5, out=A)


def _gram_is_symmetric(n: int, n_p: int) -> bool:
    """Whether np.dot(Wᵀ, W) comes out exactly symmetric for W laid out as RegressorFilter's W_f
    (columns 1.. of an (n, n_p + 1) array). numpy forms AᵀA with BLAS syrk and mirrors the
    triangle, so it does; probed once, so a numpy that did not keeps the explicit
    symmetrisation of P."""
    rng = np.random.default_rng(0)
    for _ in range(4):
        W = (rng.normal(size=(n, n_p + 1)) * 10.0 ** rng.uniform(-3, 3, size=(n, n_p + 1)))[:, 1:]
        G = np.dot(W.T, W)
        if not np.array_equal(G, G.T):
            return False
    return True


def _all_finite2(a: FloatArray, b: FloatArray) -> bool:
    """The guard's test: is the sum of all entries of a and b finite (NaN/inf propagate)?
    np.add.reduce is what ndarray.sum runs, minus its Python-level wrapper; a small 1-D `a`
    (ε) is summed as Python floats (the same sum, in another order)."""
    sa = sum(a.tolist()) if a.ndim == 1 and a.size <= 16 else _add_reduce(a, axis=None)
    return math.isfinite(sa + _add_reduce(b, axis=None))


def _p_diverged(p: FloatArray, p_bound: float, known_finite: bool = False) -> bool:
    """p not finite or max|p| > p_bound (known_finite: p was just checked finite)."""
    pl = p.tolist()  # a few entries: Python floats beat three numpy reductions
    if not known_finite and not all(map(math.isfinite, pl)):
        return True
    return bool(pl) and max(map(abs, pl)) > p_bound


def _eps_above(eps: FloatArray, eps_bound: float, tmp: FloatArray | None = None) -> bool:
    """max|ε| > eps_bound with numpy's NaN-propagating max (NaN: False)."""
    if eps.size == 0:
        return False
    # maximum.reduce is what ndarray.max runs, minus its Python-level wrapper.
    a = np.abs(eps, out=tmp) if tmp is not None and tmp.shape == eps.shape else np.abs(eps)
    return bool(_max_reduce(a, axis=None) > eps_bound)


_max_reduce = np.maximum.reduce


def rref(a: FloatArray, tol: float = 1e-9) -> FloatArray:
    """Reduced row echelon form (partial pivoting); rows below the rank are dropped."""
    r = a.astype(np.float64, copy=True)
    rows, cols = r.shape
    lead = 0
    for col in range(cols):
        if lead >= rows:
            break
        piv = lead + int(np.argmax(np.abs(r[lead:, col])))
        if abs(r[piv, col]) <= tol:
            continue
        r[[lead, piv]] = r[[piv, lead]]
        r[lead] /= r[lead, col]
        for i in range(rows):
            if i != lead:
                r[i] -= r[i, col] * r[lead]
        lead += 1
    return r[:lead]


def format_combination(row: FloatArray, names: Sequence[str], tol: float = 1e-6) -> str:
    """'j_l + h_g^2 m_l' style text for a coefficient row."""
    parts: list[str] = []
    for coef, name in zip(row, names):
        if abs(coef) <= tol:
            continue
        mag = abs(coef)
        txt = name if abs(mag - 1.0) <= tol else f"{mag:.4g} {name}"
        sign = "-" if coef < 0 else "+"
        parts.append(("-" + txt if sign == "-" else txt) if not parts else f" {sign} {txt}")
    return "".join(parts) if parts else "0"


class LSAdaptation:
    """Eq. 27 on the filtered pair (eq. 34): dp̂/dt = −H W_fᵀ ε_f, dH/dt = −H W_fᵀ W_f H.

    `step(eps, W)` filters then updates; `update(eps_f, W_f)` is the bare update (ideal tests).
    State: p_hat, H (and P = H⁻¹), frozen flag/count, excitation information matrix.
    """

    def __init__(self, settings: AdaptationSettings, dt: float, n: int):
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"LSAdaptation: dt must be finite and > 0, got {dt!r}")
        self.settings = settings
        self.dt = dt
        self.n = n
        self.n_p = n_p = len(settings.p_hat0)
        if settings.mode == "safeguarded" and settings.project and n_p != 4 and n_p != 0:
            raise ValueError("AdaptationSettings.project: the physical projection is defined for "
                             f"p = [m_l, j_l, h_g m_l, h_g^2 m_l] (4 parameters), got {n_p}")
        if settings.mode == "safeguarded" and settings.forgetting * dt >= 1.0:
            raise ValueError(f"AdaptationSettings.forgetting: β·dt must be < 1, got "
                             f"{settings.forgetting}·{dt}")
        self._H0 = settings.h0_matrix()
        self._P0 = np.linalg.inv(self._H0)
        self._safeguarded = settings.mode == "safeguarded"
        self._swapped = settings.filter_form == "swapped"
        # Forgetting blend P ← (1 − β dt) P + (β dt) P0: both factors once, not every step.
        beta_dt = settings.forgetting * dt
        self._forget = self._safeguarded and settings.forgetting > 0.0
        self._keep = 1.0 - beta_dt
        self._bP0 = beta_dt * self._P0
        self._info_keep = 1.0 - settings.excitation_forgetting * dt
        self._info_forget = settings.excitation_forgetting > 0.0
        self._project = self._safeguarded and settings.project and n_p == 4
        self._p_metric = settings.projection_metric == "covariance"
        self.filter = (RegressorFilter(settings.filter, dt, n, n_p)
                       if settings.filter is not None else None)
        # P stays exactly symmetric when P0 is and every W_fᵀ W_f is: then (P + Pᵀ)/2 is P
        # itself, and `step` (whose W_f is the filter's) skips computing it.
        self._P_stays_symmetric = (bool(np.array_equal(self._P0, self._P0.T))
                                   and _gram_is_symmetric(n, n_p))
        self._ones_out = np.ones(n * (n_p + 1))
        # The estimator state [p̂ | H | P] in one buffer (views below): the last good state is one
        # copy, and p̂, H are checked together with one reduction.
        k2 = n_p * n_p
        self._state = np.zeros(n_p + 2 * k2)
        self._good = np.zeros_like(self._state)
        self.p_hat = self._state[:n_p]
        self.H = self._state[n_p:n_p + k2].reshape(n_p, n_p)
        self.P = self._state[n_p + k2:].reshape(n_p, n_p)
        self._p_and_H = self._state[:n_p + k2]
        self._P_flat = self._state[n_p + k2:]
        self.info = np.zeros((n_p, n_p))
        self._wtw = np.zeros((n_p, n_p))
        self._sym = np.zeros((n_p, n_p))
        self._PT, self._HT = self.P.T, self.H.T  # fixed views: P and H are only written in place
        self._wte = np.zeros(n_p)
        self._dp = np.zeros(n_p)
        self._wp = np.zeros(n)
        self._u = np.zeros(n)
        self._eps_f = np.zeros(n)
        self._abs_eps = np.zeros(n)
        self._eps_bound_sq = settings.eps_bound * settings.eps_bound
        self.frozen = False
        self.frozen_count = 0
        self.projected = False
        self.diverged = False
        self._reset_on = self._safeguarded and settings.reset_ratio > 0.0
        self._a_fast = min(1.0, dt / max(settings.reset_fast_s, dt))
        self._a_slow = min(1.0, dt / max(settings.reset_slow_s, dt))
        self._e2_fast = 0.0
        self._e2_slow = 0.0
        self._since_reset = 0.0
        self.resets = 0
        self.held = 0
        self.reset()

    def reset(self, p_hat0: FloatArray | None = None) -> None:
        """Back to p̂(0), H(0) = H0, empty filter and excitation memory."""
        p0 = np.asarray(self.settings.p_hat0 if p_hat0 is None else p_hat0, dtype=np.float64)
        if p0.shape != (self.n_p,) or not np.all(np.isfinite(p0)):
            raise ValueError(f"LSAdaptation.reset: p_hat0 must be finite with shape ({self.n_p},)")
        self.p_hat[:] = p0
        self.H[:] = self._H0
        self.P[:] = self._P0
        self.info.fill(0.0)
        self._save_good()
        self._e2_fast = self._e2_slow = self._since_reset = 0.0
        self.resets = 0
        self.frozen = False
        self.frozen_count = 0
        self.projected = False
        self.diverged = False
        if self.filter is not None:
            self.filter.reset()

    def _save_good(self) -> None:
        self._good[...] = self._state

    def _revert(self) -> None:
        self._state[...] = self._good
        self.frozen = True
        self.frozen_count += 1

    def step(self, eps: FloatArray, W: FloatArray, hold: bool = False) -> FloatArray:
        """Filter (ε, W) with a/Λ(D) (eq. 34) and apply one update; returns p̂ (a view).
        hold (safeguarded mode only): the filters advance, p̂ and H stay (the sample came from a
        clamped command, ControlInput.adapt_hold); the paper's mode ignores it."""
        if hold and self._safeguarded:
            self.held += 1
            self._advance_filter_only(eps, W)
            return self.p_hat
        if self._safeguarded and not _all_finite2(eps, W):
            # Keep NaN out of the filter state too, or it would poison every later sample.
            self._revert()
            return self.p_hat
        filt = self.filter
        if filt is None:
            return self.update(eps, W)
        if not self._swapped:
            eps_f, W_f = filt.step(eps, W)
            return self._update(eps_f, W_f, True)
        p_hat = self.p_hat
        _dot(W, p_hat, out=self._wp)
        u_f, W_f = filt.step_difference(eps, self._wp, W)  # u = ε − W p̂ = −W p: no p̂ inside
        eps_f = self._eps_f
        _dot(W_f, p_hat, out=eps_f)
        eps_f += u_f
        return self._update(eps_f, W_f, True)

    def _advance_filter_only(self, eps: FloatArray, W: FloatArray) -> None:
        if self.filter is None or not _all_finite2(eps, W):
            return
        if self._swapped:
            _dot(W, self.p_hat, out=self._wp)
            self.filter.step_difference(eps, self._wp, W)
        else:
            self.filter.step(eps, W)

    def update(self, eps_f: FloatArray, W_f: FloatArray) -> FloatArray:
        """One information-form step of eq. 27 on an already filtered pair; returns p̂."""
        return self._update(eps_f, W_f, False)

    def _update(self, eps_f: FloatArray, W_f: FloatArray, from_filter: bool) -> FloatArray:
        """`update`. from_filter: W_f is this filter's last output, so (a) its whole output block
        [ε_f or u_f | W_f] is checked with one sum (u_f = ε_f − W_f p̂ is finite when ε_f and
        W_f are) and (b) when P provably stays symmetric (`_P_stays_symmetric`) its
        symmetrisation, the identity then, is skipped."""
        dt = self.dt
        safeguarded = self._safeguarded
        self.frozen = False
        self.projected = False
        if safeguarded:
            if from_filter:
                ok = math.isfinite(sum(eps_f.tolist())
                                   + _dot(self.filter.out_flat, self._ones_out))
            else:
                ok = _all_finite2(eps_f, W_f)
            if not ok:
                self._revert()
                return self.p_hat
        wtw, P, H, p_hat = self._wtw, self.P, self.H, self.p_hat
        e2 = self._watch_for_change(eps_f) if self._reset_on else math.nan
        W_fT = W_f.T
        _dot(W_fT, W_f, out=wtw)
        wtw *= dt
        if self._info_forget:
            self.info *= self._info_keep
        self.info += wtw
        if self._forget:
            # P ← P − β dt (P − P0): a convex blend toward P0, then the new information.
            P *= self._keep
            P += self._bP0
        P += wtw
        sym = self._sym
        if not (from_filter and self._P_stays_symmetric):
            _symmetrise(P, self._PT, sym)
        # H = P⁻¹, symmetrised straight from the inverse (same rounding as copying it first).
        res = _inv(P, self._P_flat)
        np.add(res, res.T, out=sym)
        np.multiply(sym, 0.5, out=H)
        _dot(W_fT, eps_f, out=self._wte)
        dp = self._dp
        _dot(H, self._wte, out=dp)
        dp *= dt
        p_hat -= dp
        if safeguarded:
            if self._project:
                if self._p_metric and p_hat[1] < 0.0:
                    # j_l ≥ 0 in the metric of P = H⁻¹: p̂ ← p̂ − H e_j ĵ/H_jj (see docstring).
                    p_hat -= H[:, 1] * (p_hat[1] / H[1, 1])
                    p_hat[1] = 0.0
                    self.projected = True
                self.projected = project_physical(p_hat) or self.projected
            # p̂ and H are adjacent in the state buffer: one sum covers both (NaN/inf propagate).
            if not _finite_sum(self._p_and_H):
                self._revert()
                return p_hat
        self._save_good()
        s = self.settings
        # max|ε_f| > eps_bound would make |ε_f|² ≥ eps_bound² (a rounded sum of squares is at
        # least its largest rounded term), so below that only p̂ can have diverged.
        self.diverged = _p_diverged(p_hat, s.p_bound, safeguarded) or (
            not e2 < self._eps_bound_sq and _eps_above(eps_f, s.eps_bound, self._abs_eps))
        return p_hat

    def _watch_for_change(self, eps_f: FloatArray) -> float:
        """Covariance reset when the prediction error jumps (AdaptationSettings docstring).
        Returns |ε_f|²."""
        s = self.settings
        e2 = float(_dot(eps_f, eps_f))
        self._e2_fast += self._a_fast * (e2 - self._e2_fast)
        self._e2_slow += self._a_slow * (e2 - self._e2_slow)
        self._since_reset += self.dt
        if (self._since_reset >= s.reset_holdoff_s
                and self._e2_fast > s.reset_ratio * self._e2_slow + s.reset_floor):
            self.P[:] = self._P0
            self.resets += 1
            self._since_reset = 0.0
        return e2

    def lyapunov(self, p_true: FloatArray) -> float:
        """V = p̃ᵀ H⁻¹ p̃ (eq. 28), p̃ = p̂ − p."""
        pt = self.p_hat - np.asarray(p_true, dtype=np.float64)
        return float(pt @ self.P @ pt)

    # --- excitation monitor -------------------------------------------------------------------

    def excitation_rank(self) -> int:
        """Numerical rank of the accumulated information ∫ W_fᵀ W_f dt."""
        sv = np.linalg.svd(self.info, compute_uv=False)
        if sv.size == 0 or sv[0] <= 0.0:
            return 0
        return int(np.sum(sv > self.settings.rank_rtol * sv[0]))

    def identified_basis(self) -> FloatArray:
        """Rows spanning the identified parameter combinations: the RREF basis of the range of
        the information matrix (combinations c·p that the data pins down)."""
        rank = self.excitation_rank()
        if rank == 0:
            return np.zeros((0, self.n_p))
        _, _, vt = np.linalg.svd(self.info)
        return rref(vt[:rank], tol=1e-9)

    def identified_combinations(self) -> list[str]:
        """Readable identified combinations, e.g. ['j_l + h_g^2 m_l', 'h_g m_l'] for exo7."""
        basis = self.identified_basis()
        # Snap to clean coefficients: the structural dependencies are exact (0/1 entries).
        return [format_combination(np.round(row, 6), self.settings.param_names) for row in basis]

    def combination_values(self, p: FloatArray) -> FloatArray:
        """The identified combinations evaluated at p (e.g. for p̂ and for p_true)."""
        return self.identified_basis() @ np.asarray(p, dtype=np.float64)
