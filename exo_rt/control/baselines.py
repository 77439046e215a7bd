"""The inverse-inertia adaptive impedance baseline of Lu & Meng 1991 (the paper's ref. [9]).

Same control law as eq. 12 (with F_c = −K_c e), different adaptation. From eq. 18,
ε = M̂ s + K_c e = W p̃ with s = ë + C_n ė + K_n e, so the impedance error the law observes,

    z = M_d (s + M̂⁻¹ K_c e) = M_d M̂⁻¹ W p̃ = Φ p̃,    Φ = M_d M̂⁻¹ W,

is linear in p̃ through a regressor that needs the inverse of the estimated inertia matrix, and
the gradient law p̂̇ = −Γ Φᵀ z makes ½ p̃ᵀ Γ⁻¹ p̃ non-increasing (−|z|²) — while M̂ is invertible.
No projection and no guard: p̂ may leave the physical set, M̂ = M(q, p̂) may become singular
(e.g. when j_l + h_g² m_l cancels the torso's own inertia) and then M̂⁻¹ W blows up (paper fig. 14).
Each step really solves with M̂ and reports cond(M̂) in diagnostics["cond_M_hat"].
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from exo_rt.control.adaptation import AdaptationSettings
from exo_rt.control.filters import RegressorFilter
from exo_rt.control.laws import AdaptiveLaw
from exo_rt.control.types import (ControlInput, ControlOutput, FloatArray, ImpedanceParams,
                                  fast_dot as _dot)


class LuMengAdaptation:
    """p̂̇ = −Γ Φ_fᵀ z_f, Γ = diag(γ) (a scalar γ: γ I), explicit Euler at dt, on the
    a/Λ(D)-filtered pair (eqs. 34, 35). No projection, no guard: the inverse-inertia law as is.

    filter_form follows AdaptationSettings (same reason as the LS law): "eq34" filters z and Φ
    and pairs them as if p̃ were constant; "swapped" filters the p̂-free part u = z − Φ p̂ = −Φ p
    and forms z_f = Φ_f p̂ + u_f with the current p̂ (identical when p̂ is constant). Φ still
    contains M̂⁻¹ = M(q, p̂)⁻¹ of every step, so the inverse the paper avoids is always used.
    """

    def __init__(self, settings: AdaptationSettings, dt: float, n: int,
                 gamma: float | Sequence[float]):
        self.n_p = len(settings.p_hat0)
        g = np.asarray(gamma, dtype=np.float64)
        if g.ndim == 0:
            g = np.full(self.n_p, float(g))
        if g.shape != (self.n_p,) or not (np.all(np.isfinite(g)) and np.all(g > 0)):
            raise ValueError(f"LuMengLaw: gamma must be a finite number > 0 or {self.n_p} of "
                             f"them, got {gamma!r}")
        self.settings = settings
        self.dt = dt
        self.gamma = g
        self._gdt = g * dt
        self._swapped = settings.filter_form == "swapped"
        self.filter = (RegressorFilter(settings.filter, dt, n, self.n_p)
                       if settings.filter is not None else None)
        self.p_hat = np.zeros(self.n_p)
        self._g = np.zeros(self.n_p)
        self._u = np.zeros(n)
        self._zf = np.zeros(n)
        self.frozen, self.frozen_count, self.projected, self.diverged = False, 0, False, False
        self.reset()

    def reset(self, p_hat0: FloatArray | None = None) -> None:
        self.p_hat[:] = self.settings.p_hat0 if p_hat0 is None else p_hat0
        self.diverged = False
        if self.filter is not None:
            self.filter.reset()

    def step(self, z: FloatArray, phi: FloatArray) -> FloatArray:
        if self.filter is not None:
            if self._swapped:
                _dot(phi, self.p_hat, out=self._u)
                u_f, phi = self.filter.step_difference(z, self._u, phi)
                _dot(phi, self.p_hat, out=self._zf)
                self._zf += u_f
                z = self._zf
            else:
                z, phi = self.filter.step(z, phi)
        _dot(phi.T, z, out=self._g)
        self._g *= self._gdt
        self.p_hat -= self._g
        pl = self.p_hat.tolist()  # four Python floats: cheaper than numpy's reductions
        self.diverged = (not all(map(math.isfinite, pl))
                         or max(map(abs, pl)) > self.settings.p_bound)
        return self.p_hat


class LuMengLaw(AdaptiveLaw):
    """Eq. 12 control with the Lu-Meng inverse-inertia adaptation (module docstring).

    gamma: the adaptation gain Γ = diag(γ) (scalar: γ I; the gradient law has no covariance to
    shrink). Default 600, measured on exo7 (exo_rt.sim.scenarios, 12 s, realistic sensors): the
    law's effective gain is Γ Φᵀ Φ with Φ ∝ M̂⁻¹, so γ is chosen on the nonsingular case. γ = 2000
    diverged in exo7-adaptive (p̂ grew until the torques saturated, cond(M̂) ≤ 1e5: not a
    singularity); γ = 20-200 converged slowly (h_g m_l 13.3-16.0 at 12 s, j_l + h_g² m_l up to 6 %
    off); γ = 600 converges (both combinations within 1 % at 12 s).
    Diagnostics: cond_M_hat (float, every step), singular (solve failed), diverged.
    """

    name = "lu_meng"

    def __init__(self, robot: Any, dt: float, impedance: ImpedanceParams | None = None,
                 settings: AdaptationSettings | None = None,
                 gamma: float | Sequence[float] = 600.0,
                 check_inputs: bool = True):
        self._gamma = gamma
        super().__init__(robot, dt, impedance, settings, check_inputs)
        n, n_p = self.n, self.adaptation.n_p
        self._rhs = np.zeros((n, n_p + 1))
        self._rhs_W, self._rhs_e = self._rhs[:, :n_p], self._rhs[:, n_p]
        self._phi = np.zeros((n, n_p))
        self._z = np.zeros(n)
        self._md = 1.0 / self._inv_md
        self._md_col = self._md[:, None]
        self._eps_applied = False  # its z is built from eq. 18's s = ë + C_n ė + K_n e

    def _make_adaptation(self) -> Any:
        return LuMengAdaptation(self.settings, self.dt, self.n, self._gamma)

    def step(self, inp: ControlInput) -> ControlOutput:
        self._begin(inp)
        d = self._diag
        if self._estimate_unusable():
            d["cond_M_hat"] = float("nan")
            return self.out
        try:
            self._control(inp)
        except ValueError:
            # The model refuses a load whose total body mass vanished: that is divergence too.
            self.adaptation.p_hat.fill(np.nan)
            self._estimate_unusable()
            d["cond_M_hat"] = float("inf")
            return self.out
        if not inp.fresh:
            # A stale or incomplete sample: τ from p̂_k, the adaptation is not stepped on it.
            return self.out
        n_p = self.adaptation.n_p
        self._rhs_W[...] = self._regressor(inp)  # W alone: Y0 is not used here
        np.multiply(self._kc, self.out.e, out=self._rhs_e)
        try:
            d["cond_M_hat"], x = _cond_and_solve(self._M, self._rhs)
            d["singular"] = False
        except np.linalg.LinAlgError:
            # Exactly singular (solve) or so far gone that the SVD does not converge (cond).
            d["cond_M_hat"] = float("inf")
            x = np.full_like(self._rhs, np.nan)
            d["singular"] = True
        np.multiply(self._md_col, x[:, :n_p], out=self._phi)
        np.add(self._s, x[:, n_p], out=self._z)
        self._z *= self._md
        ad = self.adaptation
        ad.step(self._z, self._phi)
        self.out.p_hat[...] = ad.p_hat
        d["diverged"] = ad.diverged
        d["frozen"], d["frozen_count"], d["projected"] = False, 0, False
        return self.out


# The gufuncs behind np.linalg.svd(compute_uv=False) and np.linalg.solve, minus their Python-level
# checks (~10 us per cycle together).
_linalg = getattr(np.linalg, "_umath_linalg", None)
_raw_svd = getattr(_linalg, "svd", None)
_raw_solve = getattr(_linalg, "solve", None)
_add_reduce = np.add.reduce


def _cond_and_solve(M: FloatArray, rhs: FloatArray) -> tuple[float, FloatArray]:
    """(float(np.linalg.cond(M)), np.linalg.solve(M, rhs)), bit for bit.

    The raw gufuncs run on a finite M with floating-point errors ignored, as inside numpy's
    wrappers; a result is kept only when it is the plain case (finite singular values with a
    non-zero smallest one, a finite solution). Anything else is recomputed by np.linalg itself,
    so non-convergence and exact singularity raise LinAlgError as before.
    """
    if _raw_svd is None or _raw_solve is None or not math.isfinite(_add_reduce(M, axis=None)):
        return float(np.linalg.cond(M)), np.linalg.solve(M, rhs)
    with np.errstate(all="ignore"):
        sv = _raw_svd(M, signature="d->d")
        x = _raw_solve(M, rhs, signature="dd->d")
    s_max, s_min = float(sv[0]), float(sv[-1])
    if math.isfinite(s_max) and math.isfinite(s_min) and s_min > 0.0:
        cond = s_max / s_min
    else:
        cond = float(np.linalg.cond(M))
    if not math.isfinite(_add_reduce(x, axis=None)):
        x = np.linalg.solve(M, rhs)
    return cond, x
