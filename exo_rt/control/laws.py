"""Impedance control laws: proposed (eq. 7), common (eq. 3), adaptive (eq. 12 + eq. 27),
fixed wrong load (eq. 7 with a fixed p), no control; and the `make_law` factory.

All laws share: the desired-impedance generator of eq. 5 (q_d = q0 + δ), the model terms of
`exo_rt.model` (M, h, B, W), a preallocated `ControlOutput` overwritten each `step`.

The paper uses f, the link moments, directly as the forcing of the joint-space impedance (eqs. 5,
7, 8: "local coordinates q ... are themselves considered as task space", f "of moment type"),
while −B f cancels the physical coupling of eq. 6. That needs m = n, checked at construction.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from exo_rt.control.adaptation import AdaptationSettings, LSAdaptation
from exo_rt.control.impedance import DesiredImpedance
from exo_rt.control.types import (ControlInput, ControlOutput, FloatArray, ImpedanceParams,
                                  check_input, fast_dot as _dot)


class _ImpedanceLaw:
    """Shared state and helpers: generator of eq. 5, model buffers, output.

    Per-cycle layout (why: a ufunc on a (k, n) block costs about what one on (n,) costs, and the
    per-joint arithmetic of eqs. 5, 7 is the same on every row, so pairing rows halves the calls
    without changing a single rounding): the inputs are staged as the rows of one block
    [q; q̇; q̈; q0; q̇0; q̈0; f], the desired motion is [q_d; q̇_d; q̈_d], the errors [e; ė] and
    [e0; ė0]. out.q_d, out.e, ... are rows of those blocks.
    """

    name = "base"

    def __init__(self, robot: Any, dt: float, impedance: ImpedanceParams | None = None,
                 check_inputs: bool = True, n_p_out: int | None = None, with_eps: bool = False):
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"{type(self).__name__}: dt must be finite and > 0, got {dt!r}")
        self.robot = robot
        self.dt = float(dt)
        self.n = n = int(robot.nv)
        self.m = m = len(robot.link_names)
        if m != n:
            raise ValueError(f"{type(self).__name__}: eq. 5 drives the joint-space impedance with "
                             f"the link moments f, so m (links, {m}) must equal n (joints, {n})")
        self.impedance = impedance if impedance is not None else ImpedanceParams()
        md, cd, kd = self.impedance.vectors(n)
        self._inv_md, self._cd, self._kd = 1.0 / md, cd, kd
        self._cn, self._kn = cd / md, kd / md  # eq. 17
        self._kc_pair = np.array([kd, cd])     # against [e0; ė0]
        self.check_inputs = check_inputs
        self.data = robot.create_data()
        self.generator = DesiredImpedance(self.impedance, n, self.dt)
        self._x = np.zeros((len(_INPUT_FIELDS), n))      # staged inputs, _INPUT_FIELDS order
        (self._xq, self._xv, self._xa, self._xq0, self._xv0, self._xa0, self._xf) = self._x
        self._qv, self._user = self._x[0:2], self._x[3:6]
        # Σ 1·x over the block: a sum of every input entry in one BLAS call (NaN/inf propagate).
        self._x_flat, self._x_ones = self._x.reshape(-1), np.ones(self._x.size)
        self._own_input = ControlInput(0.0, *self._x_rows())
        self._q0v0 = self._x[3:5]
        self._qd = np.zeros((3, n))                         # [q_d; q̇_d; q̈_d]
        self._qdvd = self._qd[0:2]
        self._ee = np.zeros((2, n))                         # [e; ė]
        self._e0 = np.zeros((2, n))                         # [e0; ė0 = q̇ − q̇0]
        self.out = ControlOutput(
            tau=np.zeros(n), q_d=self._qd[0], v_d=self._qd[1], a_d=self._qd[2], e=self._ee[0],
            e0=self._e0[0], p_hat=None if n_p_out is None else np.zeros(n_p_out),
            eps=np.zeros(n) if with_eps else None, diagnostics={})
        # M, h of the current cycle: the model's own arrays (RobotModel.dynamics) or this law's
        # ModelData buffers (copied into only if a model returns other arrays).
        self._M = self.data.M if hasattr(self.data, "M") else np.zeros((n, n))
        self._h = self.data.h if hasattr(self.data, "h") else np.zeros(n)
        self._dynamics = getattr(robot, "dynamics", None)
        # A configuration-independent B (planar chains, RobotModel.cuff_map_is_constant) is read
        # once; otherwise cuff_map runs every cycle.
        self._B = None
        if getattr(robot, "cuff_map_is_constant", False):
            self._B = np.array(robot.cuff_map(self.data, np.zeros(n)))
            self._B.setflags(write=False)
        self._Bf = np.zeros(n)
        self._shape_n = (n,)
        self._r = np.zeros(n)   # the bracket of eq. 7 / 12: commanded joint acceleration
        self._t1 = np.zeros(n)
        self._t2 = np.zeros(n)
        self._tt = np.zeros((2, n))
        self._tt_k, self._tt_c = self._tt
        self._ed = self._ee[1]  # ė

    def reset(self) -> None:
        """Re-arm the impedance generator from zero deviation (δ = δ̇ = 0)."""
        self.generator.reset()

    def arm_from(self, q: FloatArray, v: FloatArray, q0: FloatArray, v0: FloatArray) -> None:
        """Start the desired motion at the measured robot state (δ0 = q − q0, δ̇0 = q̇ − q̇0):
        e = 0 at arming, no jump; the deviation then decays with the desired impedance."""
        self.generator.reset(np.subtract(q, q0), np.subtract(v, v0))

    def _begin(self, inp: ControlInput) -> ControlOutput:
        """Validate and stage the input, run eq. 5, [e; ė] = [q; q̇] − [q_d; q̇_d] and
        [e0; ė0] = [q; q̇] − [q0; q̇0]."""
        if self.check_inputs:
            if not self._stage_checked(inp):
                check_input(inp, self.n, self.m, f"{type(self).__name__}.step(t={inp.t})")
        else:
            self._stage(inp)
        k = inp.elapsed_periods
        if k != 1:
            self.generator.catch_up(_periods(k, type(self).__name__) - 1)
        self.generator.step_block(self._user, self._xf, self._qd)
        np.subtract(self._qv, self._qdvd, out=self._ee)
        np.subtract(self._qv, self._q0v0, out=self._e0)
        return self.out

    def _x_rows(self) -> tuple[FloatArray, ...]:
        return (self._xq, self._xv, self._xa, self._xq0, self._xv0, self._xa0, self._xf)

    @property
    def staging_block(self) -> FloatArray:
        """The (7, n) block the inputs are staged in, rows in `_INPUT_FIELDS` order."""
        return self._x

    def staging_input(self) -> ControlInput:
        """A ControlInput whose q … f are this law's staging rows (`staging_block`). A caller
        that fills it in place (ControlPipeline) spares `step` the copies; any other ControlInput
        is staged by copy. tau_applied / adapt_hold are the caller's to set."""
        return ControlInput(0.0, *self._x_rows())

    def _is_staged(self, inp: ControlInput) -> bool:
        """Whether inp's arrays are this law's own staging rows (filled in place)."""
        own = self._own_input
        return (inp.q is own.q and inp.v is own.v and inp.a is own.a and inp.q0 is own.q0
                and inp.v0 is own.v0 and inp.a0 is own.a0 and inp.f is own.f)

    def _stage(self, inp: ControlInput) -> None:
        if self._is_staged(inp):
            return
        x = self._x
        x[0] = inp.q
        x[1] = inp.v
        x[2] = inp.a
        x[3] = inp.q0
        x[4] = inp.v0
        x[5] = inp.a0
        x[6] = inp.f

    def _stage_checked(self, inp: ControlInput) -> bool:
        """Stage the input if it is what `check_input` accepts without a doubt: exact ndarrays of
        shape (n,) (m = n) whose entries sum to finite numbers (check_input's own per-array test;
        the sum over the staged block is the sum of those sums, in another order, and a finite
        total implies finite entries). False means "let check_input decide" (before or after
        staging)."""
        shape, x = self._shape_n, self._x
        if not self._is_staged(inp):
            for i, arr in enumerate((inp.q, inp.v, inp.a, inp.q0, inp.v0, inp.a0, inp.f)):
                if type(arr) is not np.ndarray or arr.shape != shape:
                    return False
                x[i] = arr
        return math.isfinite(_dot(self._x_flat, self._x_ones))

    def _model(self, inp: ControlInput, p: FloatArray | None) -> None:
        """M(q,p), h(q,v,p) into this law's buffers, B f (model views are transient: used before
        the next model call)."""
        r, d, q = self.robot, self.data, self._xq
        if self._dynamics is not None:
            # one load selection for both terms; the returned arrays are used as they are
            self._M, self._h = self._dynamics(d, q, self._xv, p)
        else:
            M = r.mass_matrix(d, q, p)
            if M is not self._M:
                np.copyto(self._M, M)
            h = r.nonlinear(d, q, self._xv, p)
            if h is not self._h:
                np.copyto(self._h, h)
        B = self._B if self._B is not None else r.cuff_map(d, q)
        _dot(B, self._xf, out=self._Bf)

    def _eq7_bracket(self, inp: ControlInput) -> None:
        """r = q̈0 − M_d⁻¹ (C_d ė0 + K_d e0 − f)  (eqs. 7, 12), into self._r."""
        np.multiply(self._kc_pair, self._e0, out=self._tt)  # [K_d e0; C_d ė0]
        t1 = self._t1
        np.add(self._tt_c, self._tt_k, out=t1)
        t1 -= self._xf
        t1 *= self._inv_md
        np.subtract(self._xa0, t1, out=self._r)

    def _tau_from_bracket(self) -> None:
        """τ = M r − B f + h (eq. 7 form), into out.tau."""
        tau = self.out.tau
        _dot(self._M, self._r, out=tau)
        tau -= self._Bf
        tau += self._h


_INPUT_FIELDS = ("q", "v", "a", "q0", "v0", "a0", "f")


def _periods(k: Any, where: str) -> int:
    """elapsed_periods as an int >= 1 (ValueError naming the caller otherwise)."""
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise ValueError(f"{where}: elapsed_periods must be an int >= 1, got {k!r}")
    return int(k)


def _load_vector(robot: Any, p: Any, where: str) -> FloatArray | None:
    n_p = int(robot.n_load_params)
    if n_p == 0:
        return None
    arr = np.asarray(robot.p_true if p is None else p, dtype=np.float64)
    if arr.shape != (n_p,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{where}: load parameters p must be {n_p} finite numbers, got {p!r}")
    return arr.copy()


class ProposedLaw(_ImpedanceLaw):
    """Eq. 7 with the known model: τ = M (q̈0 − M_d⁻¹(C_d ė0 + K_d e0 − f)) − B f + h.

    Closed loop: M_d ë0 + C_d ė0 + K_d e0 = f (eq. 8) and, with eq. 5, M_d ë + C_d ė + K_d e = 0
    (eq. 9). `p`: the model's load (default robot.p_true, the known-load case).
    """

    name = "proposed"

    def __init__(self, robot: Any, dt: float, impedance: ImpedanceParams | None = None,
                 p: FloatArray | None = None, check_inputs: bool = True):
        super().__init__(robot, dt, impedance, check_inputs)
        self.p = _load_vector(robot, p, type(self).__name__)

    def step(self, inp: ControlInput) -> ControlOutput:
        self._begin(inp)
        self._model(inp, self.p)
        self._eq7_bracket(inp)
        self._tau_from_bracket()
        return self.out


class FixedLoadLaw(ProposedLaw):
    """Eq. 7 with a fixed, wrong load p (what the adaptive law improves on)."""

    name = "fixed_load"

    def __init__(self, robot: Any, dt: float, p: FloatArray, impedance: ImpedanceParams | None = None,
                 check_inputs: bool = True):
        if p is None:
            raise ValueError("FixedLoadLaw: p (the fixed, assumed load) is required")
        super().__init__(robot, dt, impedance, p, check_inputs)


class CommonLaw(_ImpedanceLaw):
    """The paper's baseline, eq. 3 with J^T → B:
    τ = −B f + h + M (q̈_d − M_d⁻¹ (C_d ė + K_d e + B f)),  e = q − q_d,
    closed loop M_d ë + C_d ė + K_d e = −B f (eq. 4).

    How q_d is produced: the exoskeleton has no predetermined path, so q_d comes from the
    impedance relation driven by the measured f around the measured motion q0 — the same
    generator as eq. 5: q_d = q0 + δ, q̇_d = q̇0 + δ̇, q̈_d = q̈0 + δ̈ with M_d δ̈ + C_d δ̇ + K_d δ = f.
    When the daemon feeds q0 from the robot's own encoders (one sample old, NOTES.md), this is
    exactly "q_d from eq. 4 computed from measured q and f". Unlike eq. 7, the interface moment
    then acts as a disturbance on e (eq. 4), which is the paper's point.
    """

    name = "common"

    def __init__(self, robot: Any, dt: float, impedance: ImpedanceParams | None = None,
                 p: FloatArray | None = None, check_inputs: bool = True):
        super().__init__(robot, dt, impedance, check_inputs)
        self.p = _load_vector(robot, p, type(self).__name__)

    def step(self, inp: ControlInput) -> ControlOutput:
        o = self._begin(inp)
        self._model(inp, self.p)
        np.multiply(self._cd, self._ed, out=self._t1)
        np.multiply(self._kd, o.e, out=self._t2)
        self._t1 += self._t2
        self._t1 += self._Bf
        self._t1 *= self._inv_md
        np.subtract(o.a_d, self._t1, out=self._r)
        self._tau_from_bracket()
        return o


class NoControl(_ImpedanceLaw):
    """τ = 0 (the robot is passive); q_d, e, e0 are still reported for comparison."""

    name = "no_control"

    def step(self, inp: ControlInput) -> ControlOutput:
        self._begin(inp)
        self.out.tau.fill(0.0)
        return self.out


class AdaptiveLaw(_ImpedanceLaw):
    """Eq. 12 with the LS adaptation of eq. 27 (filter eqs. 34, 35):

        τ = M̂ (q̈0 − M_d⁻¹ (C_d (q̇ − q̇0) + K_d (q − q0) − f)) − B f + ĥ + F_c,   F_c = −K_c e

    M̂ = M(q, p̂), ĥ = h(q, q̇, p̂). F_c = −K_c e is the stabilising sign (NOTES.md); the paper's
    F_c = K_c e lowers the closed-loop stiffness. Adaptation error (eq. 18 with that sign):

        ε = M̂ (ë + C_n ė + K_n e) + K_c e = W (p̂ − p),   ë = q̈ − q̈_d,   W = W(q, q̇, q̈).

    ε form (AdaptationSettings.eps_form; "auto": "applied" for ls_safeguarded, eq. 18 for
    ls_paper and Lu-Meng). Eq. 18 is what substituting eq. 12 into the plant gives *if the τ the
    law commands now is the τ that acts on the measured q̈*. In the loop it is not: the q̈ of
    sample k (backward difference of q̇) was produced by the setpoints applied over the previous
    period, not by τ_k, and the plant's actuators (limiter, lag) differ from τ_k again. With
    τ_applied = r(q)·u_applied of the last period (ControlInput.tau_applied, filled by
    ControlPipeline) the plant M q̈ + h = τ_applied + B f gives, exactly and for any τ,

        ε = M̂ q̈ + ĥ − τ_applied − B f = (M̂ − M) q̈ + (ĥ − h) = W (p̂ − p)     ("applied")

    and when τ_applied = τ of eq. 12 this is algebraically eq. 18: M̂ q̈ + ĥ − τ − B f =
    M̂ (q̈ − q̈0 + M_d⁻¹(C_d ė0 + K_d e0 − f)) + K_c e = M̂ (ë + C_n ė + K_n e) + K_c e with eq. 5.
    Measured on exo7-load-change (seed 0): eq. 18's mismatch biases j_l + h_g² m_l by up to
    +0.13..+0.3 kg m² (2-4 % at 50 kg, 3-13 % at 20 kg); with the last setpoint as τ_applied the
    bias halves, and with the pipeline's default (the setpoint one period older, matching the
    encoders' latency, through the drives' nominal lag: AppliedTorqueSettings) it is −0.2..+0.1 %
    at 50 kg and −0.3..+1.4 % at 20 kg (docs/tuning.md). Without tau_applied (a caller outside
    the pipeline) the law uses eq. 18.

    Order per step: τ_k and ε_k use p̂_k; then p̂_{k+1} is computed (reported in out.p_hat).
    Diagnostics: frozen (bool), frozen_count, diverged, projected, resets, eps_f_norm.
    """

    name = "adaptive"

    def __init__(self, robot: Any, dt: float, impedance: ImpedanceParams | None = None,
                 settings: AdaptationSettings | None = None, check_inputs: bool = True):
        n_p = int(robot.n_load_params)
        if n_p == 0:
            raise ValueError(f"{type(self).__name__}: robot {getattr(robot, 'name', '?')!r} has "
                             "no load parameters to adapt")
        super().__init__(robot, dt, impedance, check_inputs, n_p_out=n_p, with_eps=True)
        self.settings = settings if settings is not None else AdaptationSettings()
        if len(self.settings.p_hat0) != n_p:
            raise ValueError(f"{type(self).__name__}: AdaptationSettings.p_hat0 has "
                             f"{len(self.settings.p_hat0)} entries, the robot has {n_p} load params")
        self._kc = float(self.settings.k_c)
        self._eps_applied = self.settings.resolved_eps_form() == "applied"
        self.adaptation = self._make_adaptation()
        self._s = np.zeros(self.n)
        self._kce = np.zeros(self.n)
        self._w_only = getattr(robot, "load_regressor_w", None)
        self._diag: dict[str, Any] = {}
        self.out.diagnostics = self._diag
        self.reset()

    def _make_adaptation(self) -> Any:
        return LSAdaptation(self.settings, self.dt, self.n)

    def reset(self, p_hat0: FloatArray | None = None) -> None:
        super().reset()
        self.adaptation.reset(p_hat0)
        np.copyto(self.out.p_hat, self.adaptation.p_hat)

    @property
    def p_hat(self) -> FloatArray:
        return self.adaptation.p_hat

    def _eps(self, inp: ControlInput) -> None:
        """ε = M̂ (ë + C_n ė + K_n e) + K_c e (eq. 18, F_c = −K_c e), into out.eps, or in the
        "applied" form ε = M̂ q̈ + ĥ − τ_applied − B f (class docstring) when the input carries a
        finite tau_applied. Needs self._kce = K_c e (from `_control`) and M̂, ĥ, B f of p̂_k."""
        o = self.out
        ta = inp.tau_applied
        if (self._eps_applied and ta is not None and ta.shape == o.eps.shape
                and math.isfinite(sum(ta.tolist()))):
            eps = o.eps
            _dot(self._M, self._xa, out=eps)
            eps += self._h
            eps -= ta
            eps -= self._Bf
            return
        s, t2 = self._s, self._t2
        np.subtract(self._xa, o.a_d, out=s)
        np.multiply(self._cn, self._ed, out=t2)
        s += t2
        np.multiply(self._kn, o.e, out=t2)
        s += t2  # s = ë + C_n ė + K_n e, kept for the Lu-Meng baseline
        _dot(self._M, s, out=o.eps)
        o.eps += self._kce

    def _control(self, inp: ControlInput) -> None:
        o = self.out
        # p̂_k: the model reads it here, before the adaptation moves it.
        self._model(inp, self.adaptation.p_hat)
        self._eq7_bracket(inp)
        self._tau_from_bracket()
        np.multiply(self._kc, o.e, out=self._kce)
        o.tau -= self._kce  # F_c = −K_c e
        self._eps(inp)

    def _regressor(self, inp: ControlInput) -> FloatArray:
        """W(q, q̇, q̈) of section 3 (Y0 is not needed by the adaptation)."""
        if self._w_only is not None:
            return self._w_only(self.data, self._xq, self._xv, self._xa)
        return self.robot.load_regressor(self.data, self._xq, self._xv, self._xa)[0]

    def _estimate_unusable(self) -> bool:
        """A non-finite p̂ (possible in the unguarded paper mode or Lu-Meng) cannot build M̂:
        report NaN torques and `diverged` instead of raising, so the daemon's safety decides."""
        p_hat = self.adaptation.p_hat
        # sum() of the few Python floats: the cheapest finiteness test (NaN/inf propagate).
        if math.isfinite(sum(p_hat.tolist())) or np.all(np.isfinite(p_hat)):
            return False
        self.out.tau.fill(np.nan)
        self.out.eps.fill(np.nan)
        np.copyto(self.out.p_hat, self.adaptation.p_hat)
        self._diag["diverged"] = True
        return True

    def step(self, inp: ControlInput) -> ControlOutput:
        self._begin(inp)
        if self._estimate_unusable():
            return self.out
        self._control(inp)
        ad = self.adaptation
        if not inp.fresh:
            # A stale or incomplete sample: τ from p̂_k, but nothing is learnt from it.
            return self.out
        ad.step(self.out.eps, self._regressor(inp), hold=inp.adapt_hold)
        self.out.p_hat[...] = ad.p_hat
        d = self._diag
        d["frozen"] = ad.frozen
        d["frozen_count"] = ad.frozen_count
        d["diverged"] = ad.diverged
        d["projected"] = ad.projected
        d["resets"] = ad.resets
        return self.out


def __getattr__(name: str) -> Any:
    # make_law moved to exo_rt.control.registry (issue 13: laws <-> baselines import cycle);
    # the old spelling stays importable, resolved lazily so this module imports no baseline.
    if name == "make_law":
        from exo_rt.control.registry import make_law
        return make_law
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
