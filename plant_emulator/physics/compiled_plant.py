"""PlantEngine: the Plant's per-period state laid out for the numba kernels
(`compiled_kernels`), and the period that calls them around Pinocchio's ABA.

The plant's own arrays (q, q̇, q̈, the user's motion, f, τ_act, the actuators' y, u, r, the
end-stop damping, the held torque) are rebound to rows of the engine's buffer, so `truth`, the
generic helpers (`reset`, `accel`, `end_stop_torque`) and every reader see the compiled state.
The sensors' noise is drawn from the plant's own Generator in SensorModel's order, so the
measurement stream is the generic one.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
import pinocchio as pin

from exo_rt.control.compiled import entry, load_kernels

from .gait import GaitReference, SinusoidPath, StandingProfile
from .sensors import Measurement

K = load_kernels("plant_emulator.physics.compiled_kernels")
_F64 = np.dtype(np.float64)


def _gait_params(profile: Any, n: int) -> tuple[int, int, np.ndarray]:
    """(kind, m, parameters) of a profile the kernels evaluate (exact types: a subclass may
    change the motion), in the layout `compiled_kernels._gait` reads; GAIT_PY otherwise."""
    kind = type(profile)
    if kind is GaitReference:
        m = profile._rate.size
        # rate, phase, Gc, Gs, offset, then scratch for the cos and sin of the arguments
        return K.GAIT_FOURIER, m, np.concatenate([profile._rate, profile._phase,
                                                   profile._Gc.ravel(), profile._Gs.ravel(),
                                                   profile._offset, np.zeros(2 * m)])
    if kind is SinusoidPath:
        amp, w, ph = profile._arr
        return K.GAIT_SINUSOID, amp.size, np.concatenate([amp, w, ph, [profile.offset]])
    if kind is StandingProfile:
        return K.GAIT_STANDING, n, profile.posture.astype(np.float64)
    return K.GAIT_PY, 0, np.zeros(0)


class PlantEngine:
    def __init__(self, plant: Any) -> None:
        self.plant = p = plant
        n = p.n
        S = p._S
        c = p.sensors.config
        sig = (c.velocity_noise, c.imu_angle_noise, c.imu_rate_noise, c.imu_accel_noise,
               c.cuff_noise)
        n_noise = sum(n for x in sig if x > 0.0)
        kd = max(c.encoder_latency, c.imu_latency, c.cuff_latency) + 1
        self.I = I = np.zeros(K.N_I, dtype=np.int64)
        gait_kind, gait_m, gait = _gait_params(p._profile, n)
        # O_NOISE must be right before O_D (the noise block is B[O_NOISE:O_D])
        sizes = ((K.O_P, K.N_ROWS * n), (K.O_S3, (S + 1) * 4 * n), (K.O_MATS, 5 * n * n),
                 (K.O_SC, K.N_SC), (K.O_QVA, (S + 1) * 3 * n), (K.O_TIMES, S + 1),
                 (K.O_GAIT, gait.size), (K.O_NOISE, n_noise), (K.O_D, 6 * kd * n))
        o = 0
        for key, size in sizes:
            I[key] = o
            o += size
        self.B = B = np.zeros(o)
        I[K.I_N], I[K.I_S], I[K.I_KD] = n, S, kd
        I[K.I_GAIT_KIND], I[K.I_GAIT_M] = gait_kind, gait_m
        self.gait_compiled = gait_kind != K.GAIT_PY

        def view(key: int, size: int, shape: tuple[int, ...]) -> np.ndarray:
            return B[I[key]:I[key] + size].reshape(shape)

        self.P = P = view(K.O_P, K.N_ROWS * n, (K.N_ROWS, n))
        self.S3 = view(K.O_S3, (S + 1) * 4 * n, (S + 1, 4, n))
        self.SC = SC = view(K.O_SC, K.N_SC, (K.N_SC,))
        self.D = view(K.O_D, 6 * kd * n, (6, kd, n))
        self._noise = view(K.O_NOISE, n_noise, (n_noise,))
        QVA = view(K.O_QVA, (S + 1) * 3 * n, (S + 1, 3 * n))
        QVA[...] = p._QVA
        p._QVA = QVA
        p._Q0, p._V0, p._A0 = QVA[:, :n], QVA[:, n:2 * n], QVA[:, 2 * n:]
        times = view(K.O_TIMES, S + 1, (S + 1,))
        times[...] = p._times
        p._times = times
        view(K.O_GAIT, gait.size, (gait.size,))[...] = gait
        # rebind the plant's state to rows of P (values copied first)
        for name, row in (("_q", K.Q), ("_v", K.V), ("_a", K.A), ("_f", K.F),
                          ("_tau_act", K.TAU_ACT), ("_tau", K.TAU), ("_tau_hold", K.TAU_HOLD),
                          ("_c_stop", K.C_STOP), ("_pen", K.PEN), ("_stop", K.STOP)):
            P[row] = getattr(p, name)
            setattr(p, name, P[row])
        P[K.Q0:K.A0 + 1] = p._qva0.reshape(3, n)
        p._qva0 = P[K.Q0:K.A0 + 1].reshape(-1)
        p._q0, p._v0, p._a0 = P[K.Q0], P[K.V0], P[K.A0]
        act = p.actuators
        for name, row in (("y", K.ACT_Y), ("u", K.ACT_U), ("r", K.ACT_R), ("_gain", K.ACT_GAIN),
                          ("_max_step", K.ACT_MAXSTEP)):
            P[row] = getattr(act, name)
            setattr(act, name, P[row])
        P[K.ACT_LIMIT] = act.limit
        for i in act._cyl_idx:
            a = act.actuators[i]
            P[K.ARM_AX, i], P[K.ARM_AZ, i], P[K.ARM_BX, i], P[K.ARM_BZ, i] = a._geom
            P[K.ARM_CYL, i] = 1.0
        P[K.LO], P[K.HI] = p._lo, p._hi
        SC[K.S_KSTOP] = p._k_stop
        I[K.I_HAS_PASSIVE] = 1 if p._has_passive else 0
        if p._has_passive:
            P[K.PASS_K], P[K.PASS_C] = p.robot.passive_stiffness, p.robot.passive_damping
        view(K.O_MATS, 5 * n * n, (5, n, n))[...] = np.stack([p._KA, p._CA, p._B.T, p._BKA, p._BCA])
        self._hS = (float("nan"), 0)
        # sensors
        SC[K.S_ENC_RES], SC[K.S_VEL_RES] = c.encoder_resolution, c.velocity_resolution
        SC[K.S_SIG_V:K.S_SIG_F + 1] = sig
        I[K.I_SIGMA_ON] = sum(1 << k for k, x in enumerate(sig) if x > 0.0)
        I[K.I_ENC_K], I[K.I_IMU_K], I[K.I_CUFF_K] = c.encoder_latency, c.imu_latency, c.cuff_latency
        self._rng = p.sensors.rng
        self._meas = Measurement(0.0, P[K.M_Q], P[K.M_V], P[K.M_F], P[K.M_Q0], P[K.M_V0],
                                 P[K.M_A0])
        self._aba = pin.aba
        self._begin, self._sub = entry(K.begin), entry(K.substep)
        self._substeps = range(S)
        self._draw = self._rng.standard_normal if self._noise.size else None
        self._shape = (n,)
        self._S = S
        self._qvt = (P[K.Q], P[K.V], P[K.TAU])
        self._ready_dt = float("nan")   # the dt `step` may take directly (see advance)

    def reset_sensors(self) -> None:
        """After SensorModel.reset (the bias drawn): the first sample fills every delay line."""
        self.P[K.BIAS] = self.plant.sensors.bias
        self.I[K.I_STARTED] = 0
        self.I[K.I_ENC_H] = self.I[K.I_IMU_H] = self.I[K.I_CUFF_H] = 0
        if self._noise.size:
            self._rng.standard_normal(out=self._noise)
        K.sample(self.B, self.I)

    def read(self, t: float) -> Measurement:
        m = self._meas
        m.t = t
        return m

    def step(self, u: np.ndarray, dt: float) -> None:
        """Plant.step: the setpoints are checked and clamped inside the first kernel. The
        period of the last step with the same dt (a compiled profile, the actuators' lag
        factors already set up) skips straight to the kernels, through their native entries
        (`entry`: u is an exact float64 (n,) ndarray here, the rest the engine's own)."""
        if (dt != self._ready_dt or type(u) is not np.ndarray or u.dtype is not _F64
                or u.shape != self._shape):
            self.advance(dt, True, u)
            return
        p, B, I = self.plant, self.B, self.I   # I_USE_ACT is 1 since that step
        if self._begin(B, I, u, p.t):
            p.actuators._check(u, "setpoint")   # raises, naming the actuator
        if self._draw is not None:   # before the substeps: the last one ends the period
            self._draw(out=self._noise)
        model, data, aba, sub = p._model, p._data, self._aba, self._sub
        q, v, tau = self._qvt
        for s in self._substeps:
            sub(B, I, aba(model, data, q, v, tau), s)
        p.t += dt

    def bound_step(self, dt: float, u_bound: np.ndarray,
                   noise_block: int = 256) -> Callable[[np.ndarray], None]:
        """`step(u, dt)` as a closure for a loop that steps with one dt and, after its first
        periods, always the same setpoint array `u_bound` (the simulator: the pipeline's
        u_applied row): every lookup done here, once. Any other u, or a period `step` would
        not take directly, goes through `step`. The true model is read per call (set_load).

        The sensor noise of `noise_block` periods is drawn in one call (the Generator fills
        an array in order, so the stream is the per-period one); the closure's `release()`
        (also before any period through `step`) puts the Generator where per-period draws
        would have left it: the state before the block, then the periods used drawn again.
        Call it when the loop ends."""
        p, B, I = self.plant, self.B, self.I
        if not (type(u_bound) is np.ndarray and u_bound.dtype is _F64 and u_bound.shape == self._shape):
            def plain(u: np.ndarray) -> None:
                self.step(u, dt)
            plain.release = lambda: None  # type: ignore[attr-defined]
            return plain
        begin, sub, aba, noise = self._begin, self._sub, self._aba, self._noise
        q, v, tau = self._qvt
        subs, check, step = self._substeps, p.actuators._check, self.step
        rng = self._rng
        nn = noise.size
        block = np.zeros((max(1, noise_block), nn))
        rows: list[np.ndarray] = []
        used = 0                     # rows of `block` consumed; len(rows): rows drawn
        saved: dict | None = None    # the Generator's state before the block

        def release() -> None:
            nonlocal used, saved, rows
            if saved is not None:
                rng.bit_generator.state = saved
                if used:
                    rng.standard_normal(out=block[:used].reshape(-1))
                saved, rows, used = None, [], 0

        def run(u: np.ndarray) -> None:
            nonlocal used, saved, rows
            if u is not u_bound or dt != self._ready_dt:
                release()
                step(u, dt)
                return
            if begin(B, I, u, p.t):
                check(u, "setpoint")   # raises, naming the actuator
            if nn:
                if used == len(rows):
                    release()
                    saved = rng.bit_generator.state
                    rng.standard_normal(out=block.reshape(-1))
                    rows = list(block)
                noise[:] = rows[used]
                used += 1
            model, data = p._model, p._data
            for s in subs:
                sub(B, I, aba(model, data, q, v, tau), s)
            p.t += dt
        run.release = release  # type: ignore[attr-defined]
        return run

    def advance(self, dt: float, use_actuators: bool, u: np.ndarray | None = None) -> None:
        p, P, I, SC, S3 = self.plant, self.P, self.I, self.SC, self.S3
        S = p._S
        h = dt / S
        SC[K.S_H] = h
        if not self.gait_compiled:   # else begin evaluates it (after the setpoint check)
            times = p._times
            np.multiply(p._steps, h, out=times)
            times += p.t
            if p._stacked is not None:
                p._stacked(times, p._QVA)
            else:
                p._profile.evaluate_into(times, p._Q0, p._V0, p._A0)
        act = p.actuators
        if use_actuators and (h, S) != act._hS:
            act.advance_setup(h)
            s = np.arange(1, S + 1, dtype=np.float64)[:, None]
            act._E = np.exp(-act.omega[None, :] * h * s)
            act._hS = (h, S)
            S3[:S, 3] = act._E
        I[K.I_USE_ACT] = 1 if use_actuators else 0
        B = self.B
        if u is None:
            u = P[K.ACT_U]  # already held (step_torque: unused)
        elif not (type(u) is np.ndarray and u.shape == self._shape and u.dtype == np.float64):
            act._check(u, "setpoint")   # the generic errors (shape, finiteness)
            u = np.array(u, dtype=np.float64)
        if K.begin(B, I, u, p.t):
            act._check(u, "setpoint")   # raises, naming the actuator
        if self._noise.size:            # before the substeps: the last one ends the period
            self._rng.standard_normal(out=self._noise)
        q, v, tau = P[K.Q], P[K.V], P[K.TAU]
        model, data, aba, sub = p._model, p._data, self._aba, K.substep
        for s in range(S):
            sub(B, I, aba(model, data, q, v, tau), s)
        p.t += dt
        self._ready_dt = dt if (use_actuators and self.gait_compiled and p._S == self._S
                                and act._hS == (h, S)) else float("nan")
