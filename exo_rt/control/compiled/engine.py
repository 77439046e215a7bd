"""CompiledEngine: the state of one ControlPipeline laid out for the numba kernels, and the step
that calls them around Pinocchio (kernels.pre → crba/nonLinearEffects/regressor → kernels.post).

The pipeline's public arrays (out.u_desired/u_applied/tau, the law's ControlOutput rows, the
staged ControlInput, the limiter's applied setpoints and flags, the adaptation's p̂, H, P and
information matrix) are rebound to views of the engine's buffers, so every reader of the generic
objects sees the compiled state without copies.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np
import pinocchio as pin

from exo_rt.control.adaptation import LSAdaptation
from exo_rt.control.baselines import LuMengAdaptation, LuMengLaw, _cond_and_solve
from exo_rt.control.compiled import entry, load_kernels
from exo_rt.control.laws import AdaptiveLaw, CommonLaw, FixedLoadLaw, NoControl, ProposedLaw
from exo_rt.control.limits import LimitFlags
from exo_rt.control.types import ControlInput, check_input

K = load_kernels("exo_rt.control.compiled.kernels")
_F64 = np.dtype(np.float64)

_KINDS = {NoControl: K.KIND_NONE, ProposedLaw: K.KIND_PROPOSED, FixedLoadLaw: K.KIND_PROPOSED,
          CommonLaw: K.KIND_COMMON, AdaptiveLaw: K.KIND_ADAPTIVE, LuMengLaw: K.KIND_LUMENG}


def supports(pipe: Any) -> bool:
    """Whether the compiled engine reproduces this pipeline (exact law types, a constant cuff
    map, Pinocchio's symmetric crba); anything else keeps the generic path."""
    law, robot = pipe.law, pipe.robot
    kind = _KINDS.get(type(law))
    if kind is None or getattr(law, "robot", None) is not robot:
        return False
    if not getattr(robot, "cuff_map_is_constant", False) or not getattr(robot, "_crba_symmetric", False):
        return False
    if kind == K.KIND_ADAPTIVE and type(law.adaptation) is not LSAdaptation:
        return False
    if kind == K.KIND_LUMENG and type(law.adaptation) is not LuMengAdaptation:
        return False
    if kind in (K.KIND_ADAPTIVE, K.KIND_LUMENG) and law.adaptation.n_p != 4:
        return False
    return pipe.n == pipe.m


class _Layout:
    """Offsets of the flat buffer F."""

    def __init__(self) -> None:
        self.size = 0
        self.off: dict[int, int] = {}

    def add(self, key: int, size: int) -> None:
        self.off[key] = self.size
        self.size += max(int(size), 1)


class CompiledEngine:
    def __init__(self, pipe: Any) -> None:
        self.pipe = pipe
        law, robot = pipe.law, pipe.robot
        n = pipe.n
        self.kind = kind = _KINDS[type(law)]
        self.law = law
        ad = getattr(law, "adaptation", None)
        np_ = ad.n_p if ad is not None else 0
        self.n, self.np_ = n, np_
        D = pipe._u_hist.shape[0]
        self.R = R = np.zeros((K.N_FIXED_ROWS + D, n))
        self.I = I = np.zeros(K.N_I, dtype=np.int64)
        self.FL = FL = np.zeros((4, n), dtype=np.bool_)
        lay = _Layout()
        nf = np_ + 1
        for key, size in ((K.O_B, n * n), (K.O_UMF, 9), (K.O_UMK, 9), (K.O_UMG, 9),
                          (K.O_PHAT, np_), (K.O_H, np_ * np_), (K.O_P, np_ * np_),
                          (K.O_GOOD, np_ + 2 * np_ * np_), (K.O_INFO, np_ * np_),
                          (K.O_P0, np_ * np_), (K.O_BP0, np_ * np_), (K.O_H0, np_ * np_),
                          (K.O_FX, n * nf), (K.O_FXD, n * nf), (K.O_FOUT, n * nf), (K.O_FU, n * nf),
                          (K.O_W, n * np_), (K.O_PI, 10), (K.O_PIK, 10), (K.O_PLOAD, 10 * np_),
                          (K.O_PSET, np_), (K.O_WTW, np_ * np_), (K.O_SYM, np_ * np_),
                          (K.O_WTE, np_), (K.O_DP, np_), (K.O_EPSF, n), (K.O_SC, K.N_SC),
                          (K.O_RHS, n * nf), (K.O_PHI, n * np_), (K.O_GDT, np_), (K.O_ABSE, n),
                          (K.O_FPAR, 6), (K.O_EPAR, 6)):
            lay.add(key, size)
        # p̂, H, P adjacent (LSAdaptation._state order) so the last good state is one block
        assert lay.off[K.O_H] == lay.off[K.O_PHAT] + max(np_, 1) or np_ == 0
        self.F = F = np.zeros(lay.size)
        for key, o in lay.off.items():
            I[key] = o
        self._lay = lay
        I[K.I_N], I[K.I_NP], I[K.I_KIND] = n, np_, kind
        I[K.I_CHECK] = 1 if law.check_inputs else 0
        sc = self._seg(K.O_SC, K.N_SC)
        sc[K.S_DT] = pipe.dt
        # estimator
        est = pipe.estimator
        I[K.I_EST_MODE] = 0 if est.settings.mode == "difference" else 1
        I[K.I_EST_USEV] = 1 if est.settings.use_drive_velocity else 0
        sc[K.S_INV_DT] = est._inv_dt
        eb = est._bank
        self._seg(K.O_EPAR, 6)[:] = (eb._phi_x[0, 0], eb._phi_x[1, 0], eb._phi_xd[0, 0],
                                     eb._phi_xd[1, 0], eb._gam[0, 0], eb._gam[1, 0])
        uf = pipe.user_filter
        I[K.I_UM_ON] = 0 if uf is None else 1
        if uf is not None:
            self._mat(K.O_UMF, 3, 3)[:] = uf._F
            self._mat(K.O_UMK, 3, 3)[:] = uf._K
            self._mat(K.O_UMG, 3, 3)[:] = uf._G
        # moment arms, drive model, limiter
        arms = pipe._arms
        R[K.ARM_BX], R[K.ARM_BZ] = arms._b
        R[K.ARM_AX], R[K.ARM_AZ] = arms._a
        R[K.ARM_MOTOR, arms._motors] = 1.0
        I[K.I_LAG_ON] = 1 if pipe.applied_torque.drive_lag else 0
        I[K.I_D] = D
        R[K.LAG_KEEP], R[K.LAG_MEAN] = pipe._lag_keep, pipe._lag_mean
        lim = pipe.limiter
        R[K.LIMIT], R[K.MAXSTEP] = lim.limit, lim.max_step
        R[K.INNER_LO], R[K.INNER_HI] = lim.inner_lo, lim.inner_hi
        s = lim.settings
        sc[K.S_DECAY], sc[K.S_WK], sc[K.S_WC] = s.nonfinite_decay, s.wall_stiffness, s.wall_damping
        if getattr(robot, "_has_passive", False):
            R[K.PASS_K], R[K.PASS_C] = robot.passive_stiffness, robot.passive_damping
        # the law
        R[K.INV_MD], R[K.CD], R[K.KD] = law._inv_md, law._cd, law._kd
        R[K.CN], R[K.KN], R[K.MD] = law._cn, law._kn, 1.0 / law._inv_md
        gb = law.generator._bank
        R[K.GEN_PHX0], R[K.GEN_PHX1] = gb._phi_x
        R[K.GEN_PHD0], R[K.GEN_PHD1] = gb._phi_xd
        R[K.GEN_G0], R[K.GEN_G1] = gb._gam
        B = np.asarray(law._B, dtype=np.float64)
        self._mat(K.O_B, n, n)[:] = B
        I[K.I_B_IDENTITY] = 1 if np.array_equal(B, np.eye(n)) else 0
        self._data = law.data
        self._model_p = self._data_p = None
        if kind in (K.KIND_PROPOSED, K.KIND_COMMON):
            self._model_p, self._data_p = robot._select(law.data, law.p)
        if np_:
            self._mat(K.O_PLOAD, 10, np_)[:] = robot.load.P
            self._seg(K.O_PIK, 10)[:] = robot._pi_known
            I[K.I_LOAD_COL0] = robot._load_cols.start
            self._load_jid = robot.load_joint_id
            self._pi = self._seg(K.O_PI, 10)
            self._phat = self._seg(K.O_PHAT, np_)
            self._fill_adaptation(ad, sc)
        self._dummy = np.zeros((n, max(1, 10 * robot.model.nbodies)))
        self._bind_outputs()
        self._diag = law.out.diagnostics
        self._synced: list[int] | None = None
        # the per-period calls, looked up once: native kernel entries (arguments the engine
        # owns or Pinocchio returns), Pinocchio's functions, the rows the model terms read
        self._pre, self._post = entry(K.pre), entry(K.post)
        self._vq = self._vv = self._vf = self._vq0 = self._vv0 = self._va0 = None
        self._run: Callable[[float], Any] | None = None
        self._closure_ok = kind != K.KIND_LUMENG   # bound_step's own period (else: step's)
        self._crba, self._nle = pin.crba, pin.nonLinearEffects
        self._regressor = pin.computeJointTorqueRegressor
        self._from_dyn = pin.Inertia.FromDynamicParameters
        self._known_model = robot.model
        self._inertias_p = law.data._model_p.inertias if np_ else None
        self._xq, self._xv, self._xa = R[K.X_Q], R[K.X_V], R[K.X_A]
        self._out = pipe.out
        self._sync_view = I[K.I_FROZEN:K.I_HELD + 1]

    # -- layout helpers ----------------------------------------------------------------------
    def _seg(self, key: int, size: int) -> np.ndarray:
        o = self._lay.off[key]
        return self.F[o:o + size]

    def _mat(self, key: int, r: int, c: int) -> np.ndarray:
        return self._seg(key, r * c).reshape(r, c)

    def _fill_adaptation(self, ad: Any, sc: np.ndarray) -> None:
        I, np_ = self.I, self.np_
        s = ad.settings
        flt = ad.filter
        I[K.I_FILTER_ON] = 0 if flt is None else 1
        I[K.I_SWAPPED] = 1 if ad._swapped else 0
        if flt is not None:
            fb = flt._bank
            self._seg(K.O_FPAR, 6)[:] = (fb._phi_x[0, 0, 0], fb._phi_x[1, 0, 0], fb._phi_xd[0, 0, 0],
                                         fb._phi_xd[1, 0, 0], fb._gam[0, 0, 0], fb._gam[1, 0, 0])
        sc[K.S_PBOUND] = s.p_bound
        sc[K.S_KC] = self.law._kc
        if self.kind == K.KIND_LUMENG:
            self._seg(K.O_GDT, np_)[:] = ad._gdt
            return
        I[K.I_EPS_APPLIED] = 1 if self.law._eps_applied else 0
        I[K.I_SAFE] = 1 if ad._safeguarded else 0
        I[K.I_FORGET] = 1 if ad._forget else 0
        I[K.I_INFO_FORGET] = 1 if ad._info_forget else 0
        I[K.I_PROJECT] = 1 if ad._project else 0
        I[K.I_PMETRIC] = 1 if ad._p_metric else 0
        I[K.I_RESET_ON] = 1 if ad._reset_on else 0
        I[K.I_PSYM] = 1 if ad._P_stays_symmetric else 0
        sc[K.S_KEEP], sc[K.S_INFO_KEEP] = ad._keep, ad._info_keep
        sc[K.S_A_FAST], sc[K.S_A_SLOW] = ad._a_fast, ad._a_slow
        sc[K.S_RATIO], sc[K.S_FLOOR], sc[K.S_HOLDOFF] = (s.reset_ratio, s.reset_floor,
                                                         s.reset_holdoff_s)
        sc[K.S_EBSQ], sc[K.S_EBOUND] = ad._eps_bound_sq, s.eps_bound
        self._mat(K.O_P0, np_, np_)[:] = ad._P0
        self._mat(K.O_BP0, np_, np_)[:] = ad._bP0
        self._mat(K.O_H0, np_, np_)[:] = ad._H0
        # the generic object's public arrays become views of the compiled state
        ad.p_hat = self._seg(K.O_PHAT, np_)
        ad.H = self._mat(K.O_H, np_, np_)
        ad.P = self._mat(K.O_P, np_, np_)
        ad.info = self._mat(K.O_INFO, np_, np_)

    def _bind_outputs(self) -> None:
        pipe, law, R, FL = self.pipe, self.law, self.R, self.FL
        o = law.out
        o.tau, o.q_d, o.v_d, o.a_d, o.e, o.e0 = R[K.TAU], R[K.QD], R[K.VD], R[K.AD], R[K.E], R[K.E0]
        if o.eps is not None:
            o.eps = R[K.EPS]
        if self.np_:
            o.p_hat = self._phat
            if self.kind == K.KIND_LUMENG:
                law.adaptation.p_hat = self._phat
        inp = ControlInput(0.0, R[K.X_Q], R[K.X_V], R[K.X_A], R[K.X_Q0], R[K.X_V0], R[K.X_A0],
                           R[K.X_F], tau_applied=R[K.TA])
        self.inp = inp
        lim = pipe.limiter
        lim.applied, lim.desired, lim.wall_torque = R[K.UAPP], R[K.LIM_U], R[K.LIM_TW]
        lim.flags = LimitFlags(FL[0], FL[1], FL[2], FL[3], FL)
        out = pipe.out
        out.u_desired, out.u_applied, out.tau = R[K.UDES], R[K.UAPP], R[K.TAU]
        out.control, out.inp, out.flags = o, inp, lim.flags
        pipe._inp = inp

    # -- reset / arm -----------------------------------------------------------------------
    def reset(self, u0: np.ndarray | None) -> None:
        pipe, R, I, F = self.pipe, self.R, self.I, self.F
        self._synced = None
        pipe.limiter.reset(u0)          # validates u0, writes R[UAPP] and the flags (views)
        I[K.I_APPLIED_FINITE] = 1
        I[K.I_NF_DIRTY] = 0
        I[K.I_EST_STARTED] = 0
        R[K.EST_V] = R[K.EST_A] = R[K.EST_X] = R[K.EST_XD] = 0.0
        I[K.I_UM_STARTED] = 0
        R[K.DEL] = R[K.DELD] = R[K.DELDD] = R[K.FPREV] = 0.0
        R[K.DRIVEY] = R[K.UAPP]
        R[K.UHIST:] = R[K.UAPP]
        I[K.I_UPOS] = 0
        np_ = self.np_
        if np_:
            ad = self.law.adaptation
            s = ad.settings
            self._phat[:] = s.p_hat0
            I[K.I_P_CHANGED] = 1
            for key in (K.O_FX, K.O_FXD, K.O_FOUT):
                self._seg(key, self.n * (np_ + 1))[:] = 0.0
            I[K.I_DIVERGED] = 0
            if self.kind == K.KIND_ADAPTIVE:
                self._mat(K.O_H, np_, np_)[:] = ad._H0
                self._mat(K.O_P, np_, np_)[:] = ad._P0
                self._mat(K.O_INFO, np_, np_)[:] = 0.0
                g = np_ + 2 * np_ * np_
                o = self._lay.off[K.O_PHAT]
                F[self._lay.off[K.O_GOOD]:self._lay.off[K.O_GOOD] + g] = F[o:o + g]
                sc = self._seg(K.O_SC, K.N_SC)
                sc[K.S_E2F] = sc[K.S_E2S] = sc[K.S_SINCE] = 0.0
                I[K.I_RESETS] = I[K.I_FROZEN] = I[K.I_FROZEN_COUNT] = I[K.I_PROJECTED] = 0
                ad.frozen = ad.projected = ad.diverged = False
                ad.frozen_count = ad.resets = 0

    def arm(self, meas: Any, u0: np.ndarray | None) -> None:
        self.reset(u0)
        R = self.R
        np.subtract(meas.q, meas.q0, out=R[K.DEL])
        np.subtract(meas.v, meas.v0, out=R[K.DELD])

    # -- one period ------------------------------------------------------------------------
    def step(self, meas: Any, k: int, fresh: bool) -> Any:
        R, I = self.R, self.I
        inp = self.inp
        inp.t = t = float(meas.t)
        inp.elapsed_periods = k
        inp.fresh = fresh
        q, v, f, q0, v0, a0 = meas.q, meas.v, meas.f, meas.q0, meas.v0, meas.a0
        if v is None:
            v = q
        if (q is self._vq and v is self._vv and f is self._vf and q0 is self._vq0
                and v0 is self._vv0 and a0 is self._va0):
            # the arrays `_pre_checked` checked: the native entry, no per-argument typing
            if k == 1 and fresh is True and self._closure_ok:
                run = self._run
                if run is None:
                    run = self._run = self.bound_step(meas, set_t=False)
                return run(t)
            st = self._pre(R, self.F, I, self.FL, q, v, f, q0, v0, a0, k, fresh)
        else:
            st = self._pre_checked(q, v, f, q0, v0, a0, k, fresh)
        return self._after_pre(st, t, fresh)

    def _after_pre(self, st: int, t: float, fresh: bool) -> Any:
        """The period after `pre` returned st: Pinocchio's terms and `post`, or the status's
        own path (bad input, vanished load mass, nothing more to do)."""
        R, I = self.R, self.I
        inp = self.inp
        inp.adapt_hold = I[K.I_HOLD] != 0
        kind = self.kind
        if st == K.ST_BAD_INPUT:
            law = self.law
            check_input(inp, law.n, law.m, f"{type(law).__name__}.step(t={inp.t})")
            raise ValueError(f"{type(law).__name__}.step(t={inp.t}): ControlInput is not finite")
        if st != K.ST_DONE:
            q, vv = self._xq, self._xv
            if kind == K.KIND_ADAPTIVE or kind == K.KIND_LUMENG:
                data = self._data
                if st == K.ST_MODEL_P:
                    if abs(self._pi[0]) < 1e-12:
                        return self._vanished_mass()
                    self._inertias_p[self._load_jid] = self._from_dyn(self._pi)
                    data._p_bytes = b""  # the generic selection must set p again
                model, pdata = data._model_p, data._data_p
                M = self._crba(model, pdata, q)
                h = self._nle(model, pdata, q, vv)
                reg = (self._regressor(self._known_model, data.data, q, vv, self._xa)
                       if fresh else self._dummy)
            else:
                M = self._crba(self._model_p, self._data_p, q)
                h = self._nle(self._model_p, self._data_p, q, vv)
                reg = self._dummy
            st2 = self._post(R, self.F, I, self.FL, M, h, reg)
            if st2 == K.ST_SOLVE:
                self._lumeng_solve(M)
            elif st2 < 0:
                raise np.linalg.LinAlgError("Singular matrix")
            if fresh and kind == K.KIND_ADAPTIVE:
                self._sync_adaptation()
        elif kind == K.KIND_ADAPTIVE or kind == K.KIND_LUMENG:
            if I[K.I_DIVERGED] and not math.isfinite(sum(self._phat.tolist())):
                self._diag["diverged"] = True
                if kind == K.KIND_LUMENG:
                    self._diag["cond_M_hat"] = float("nan")
        o = self._out
        o.t = t
        return o

    def bound_step(self, meas: Any, set_t: bool = True) -> Callable[[float], Any]:
        """`step(meas, 1, True)` after meas.t = t (set_t), as a closure for a measurement whose
        arrays stay the same objects (the simulator's plant measurement; checked here, once;
        `step` takes it for the arrays it remembered, and checks their identity each call):
        the common period (model terms, p̂'s load mass non-zero, `post` done) inline with every
        lookup bound, any other status through `_after_pre` as `step` takes it. Lu-Meng (its
        solve in numpy) and unchecked arrays get `step` itself."""
        v0_ = meas.v if meas.v is not None else meas.q
        arrays = (meas.q, v0_, meas.f, meas.q0, meas.v0, meas.a0)
        kind = self.kind

        def generic(t: float) -> Any:
            if set_t:
                meas.t = t
            return self.step(meas, 1, True)
        if kind == K.KIND_LUMENG or not all(
                type(x) is np.ndarray and x.dtype is _F64 and x.ndim == 1 and x.flags.writeable
                for x in arrays):
            return generic
        R, F, I, FL = self.R, self.F, self.I, self.FL
        q, v, f, q0, v0, a0 = arrays
        pre, post, after, inp, out = self._pre, self._post, self._after_pre, self.inp, self._out
        crba, nle, regressor = self._crba, self._nle, self._regressor
        xq, xv, xa, dummy = self._xq, self._xv, self._xa, self._dummy
        adaptive = kind == K.KIND_ADAPTIVE
        hold, st_model, st_model_p, st_done = K.I_HOLD, K.ST_MODEL, K.ST_MODEL_P, K.ST_DONE
        if adaptive:
            data = self._data
            model_p, data_p, known, kdata = data._model_p, data._data_p, self._known_model, data.data
            inertias, jid, pi, from_dyn = self._inertias_p, self._load_jid, self._pi, self._from_dyn
            sync = self._sync_adaptation
        else:
            model_p, data_p = self._model_p, self._data_p

        def run(t: float) -> Any:
            if set_t:
                meas.t = t
            inp.t = t
            inp.elapsed_periods = 1
            inp.fresh = True
            st = pre(R, F, I, FL, q, v, f, q0, v0, a0, 1, True)
            if st == st_model_p and adaptive and abs(pi[0]) >= 1e-12:
                inertias[jid] = from_dyn(pi)
                data._p_bytes = b""  # the generic selection must set p again
                st = st_model
            if st != st_model:
                return after(st, t, True)
            inp.adapt_hold = I[hold] != 0
            M = crba(model_p, data_p, xq)
            h = nle(model_p, data_p, xq, xv)
            st2 = post(R, F, I, FL, M, h, regressor(known, kdata, xq, xv, xa) if adaptive else dummy)
            if st2 != st_done:
                raise np.linalg.LinAlgError("Singular matrix")
            if adaptive:
                sync()
            out.t = t
            return out
        return run

    def _pre_checked(self, q: Any, v: Any, f: Any, q0: Any, v0: Any, a0: Any, k: int,
                     fresh: bool) -> int:
        """`pre` through the dispatcher (it types every argument); exact 1-D float64 ndarrays
        are remembered so that the next period with the same objects takes the native entry."""
        R, F, I, FL = self.R, self.F, self.I, self.FL
        try:
            st = K.pre(R, F, I, FL, q, v, f, q0, v0, a0, k, fresh)
        except TypeError:
            # not float64 vectors (lists, read-only or other dtypes): as the generic path would
            # read them
            a = [np.array(x, dtype=np.float64).reshape(-1) for x in (q, v, f, q0, v0, a0)]
            return K.pre(R, F, I, FL, *a, k, fresh)
        arrays = (q, v, f, q0, v0, a0)
        if all(type(x) is np.ndarray and x.dtype is _F64 and x.ndim == 1 and x.flags.writeable
               for x in arrays):
            self._vq, self._vv, self._vf, self._vq0, self._vv0, self._va0 = arrays
            self._run = None   # the closure of the arrays remembered before
        return st

    def _lumeng_solve(self, M: np.ndarray) -> None:
        d = self._diag
        rhs = self._mat(K.O_RHS, self.n, self.np_ + 1)
        try:
            d["cond_M_hat"], x = _cond_and_solve(M, rhs)
            d["singular"] = False
        except np.linalg.LinAlgError:
            d["cond_M_hat"] = float("inf")
            x = np.full_like(rhs, np.nan)
            d["singular"] = True
        K.lumeng(self.R, self.F, self.I, self.FL, x)
        d["diverged"] = bool(self.I[K.I_DIVERGED])
        d["frozen"], d["frozen_count"], d["projected"] = False, 0, False

    def _vanished_mass(self) -> Any:
        """The model refuses a load whose total body mass vanished (RobotModel._load_inertia)."""
        if self.kind != K.KIND_LUMENG:
            self.pipe.robot._load_inertia(self._phat, "p", np.zeros(10))  # raises ValueError
        self._phat.fill(np.nan)
        R = self.R
        R[K.TAU] = np.nan
        R[K.EPS] = np.nan
        self.I[K.I_DIVERGED] = 1
        self._diag["diverged"] = True
        self._diag["cond_M_hat"] = float("inf")
        K.finish(R, self.F, self.I, self.FL)
        o = self.pipe.out
        o.t = self.inp.t
        return o

    def _sync_adaptation(self) -> None:
        """The kernels' adaptation flags onto the generic object and the law's diagnostics;
        skipped while they are the ones last written (reset() forgets them)."""
        I = self.I
        s = self._sync_view.tolist()
        if s == self._synced:
            return
        self._synced = s
        d, ad = self._diag, self.law.adaptation
        ad.frozen = d["frozen"] = bool(I[K.I_FROZEN])
        ad.frozen_count = d["frozen_count"] = int(I[K.I_FROZEN_COUNT])
        ad.diverged = d["diverged"] = bool(I[K.I_DIVERGED])
        ad.projected = d["projected"] = bool(I[K.I_PROJECTED])
        ad.resets = d["resets"] = int(I[K.I_RESETS])
        ad.held = int(I[K.I_HELD])
