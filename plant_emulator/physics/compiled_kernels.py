"""numba kernels of one plant period (issue 12): cuffs, actuator dynamics, end-stops, passive
joint terms, semi-implicit Euler and the sensors, around Pinocchio's ABA called from Python.

Importing this module compiles the kernels or loads numba's cache (explicit signatures,
`cache=True`); `exo_rt.control.compiled.warm_up()` and a compiled `Plant` import it, never a
plant step. Operations mirror `plant.py`, `actuator_dynamics.py` and `sensors.py` one for one;
the cuff sums (k⊙A q0 ... per substep) are explicit loops in another order than BLAS, so they
agree to rounding (tests/test_compiled_plant.py).

Layout (all views of one flat float64 buffer B, offsets in the int64 array I): rows of the
(rows, n) array `P` (below), per-substep blocks in `S3` (S + 1, 4, n):
[FU | BF | Y | E] rows (E: the exact lag factors e^{−ω h (s+1)}), the user motion `QVA` (S + 1, 3n) as the gait writes it, ints in `I`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba.core import types as _nbt
from numba.extending import intrinsic

# rows of P
Q, V, A, Q0, V0, A0, F, TAU_ACT, TAU, TMP, PEN, STOP = 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11
ACT_Y, ACT_U, ACT_R, ACT_GAIN, ACT_MAXSTEP, ACT_LIMIT, TAU_HOLD = 12, 13, 14, 15, 16, 17, 18
LO, HI, C_STOP, PASS_K, PASS_C, K_CUFF, C_CUFF = 19, 20, 21, 22, 23, 24, 25
ARM_AX, ARM_AZ, ARM_BX, ARM_BZ, ARM_CYL = 26, 27, 28, 29, 30
M_Q, M_V, M_F, M_Q0, M_V0, M_A0 = 31, 32, 33, 34, 35, 36           # the measurement (read)
SG, BIAS = 37, 38   # sensor scratch, cuff bias
N_ROWS = 39
# I
I_N, I_S, I_USE_ACT, I_HAS_PASSIVE, I_STARTED, I_SIGMA_ON = 0, 1, 2, 3, 4, 5
I_ENC_K, I_IMU_K, I_CUFF_K, I_ENC_H, I_IMU_H, I_CUFF_H = 6, 7, 8, 9, 10, 11
# offsets of the blocks inside the one flat buffer B (fewer kernel arguments: each array
# argument costs its unboxing on every call)
O_P, O_S3, O_MATS, O_SC, O_QVA, O_D, O_NOISE, I_KD = 12, 13, 14, 15, 16, 17, 18, 19
# the user's motion: the times of the period's substeps (S + 1) and the profile's parameters
# (layout per kind: `PlantEngine._gait_params`); kind GAIT_PY: the profile is called from Python
O_TIMES, O_GAIT, I_GAIT_KIND, I_GAIT_M = 20, 21, 22, 23
N_I = 24
GAIT_PY, GAIT_FOURIER, GAIT_SINUSOID, GAIT_STANDING = 0, 1, 2, 3
# scalars in SC
S_H, S_KSTOP, S_ENC_RES, S_VEL_RES = 0, 1, 2, 3
S_SIG_V, S_SIG_Q0, S_SIG_V0, S_SIG_A0, S_SIG_F = 4, 5, 6, 7, 8
N_SC = 9

_OPTS = dict(cache=True, nogil=True)
# MATS (5, n, n): K A, C A, Bᵀ, B K A, B C A (Plant._KA, _CA, _B.T, _BKA, _BCA)
_SIG_BEGIN = "int64(float64[::1], int64[::1], float64[:], float64)"
_SIG_SAMPLE = "int64(float64[::1], int64[::1])"
_SIG_SUB = "int64(float64[::1], int64[::1], float64[:], int64)"
_SIG_END = "int64(float64[::1], int64[::1])"


@intrinsic
def _fma(typingctx, a, b, c):  # noqa: ANN001, ANN202
    """a·b + c with one rounding (llvm.fma): the accumulation of OpenBLAS's dgemm kernels, so
    the gait's two small matrix products below are np.dot's bit for bit (measured on this
    machine's DYNAMIC_ARCH kernel; tests/test_compiled_plant.py pins it)."""
    sig = _nbt.float64(_nbt.float64, _nbt.float64, _nbt.float64)

    def codegen(context, builder, signature, args):  # noqa: ANN001, ANN202
        return builder.fma(*args)
    return sig, codegen


@njit(**_OPTS)
def _gait(B, I, QVA, t0, h):  # noqa: ANN001, ANN202
    """[q0 | q̇0 | q̈0] at the substep times t0 + s·h (s = 0..S) into QVA, as the profiles'
    numpy code computes it (gait.py): GaitReference.evaluate_stacked (arguments t·rate + phase,
    cos/sin, two products with the harmonic map, + offset), SinusoidPath.evaluate per time,
    StandingProfile (the posture, zero rates)."""
    n, S, kind, m = I[I_N], I[I_S], I[I_GAIT_KIND], I[I_GAIT_M]
    times = B[I[O_TIMES]:I[O_TIMES] + S + 1]
    for s in range(S + 1):
        times[s] = float(s) * h + t0
    g = I[O_GAIT]
    n3 = 3 * n
    if kind == GAIT_FOURIER:
        rate, phase = B[g:g + m], B[g + m:g + 2 * m]
        o = g + 2 * m
        Gc = B[o:o + m * n3].reshape((m, n3))
        o += m * n3
        Gs = B[o:o + m * n3].reshape((m, n3))
        o += m * n3
        off = B[o:o + n3]
        o += n3
        c, sn = B[o:o + m], B[o + m:o + 2 * m]
        for s in range(S + 1):
            ts = times[s]
            for j in range(m):
                arg = ts * rate[j]
                arg += phase[j]
                c[j] = math.cos(arg)
                sn[j] = math.sin(arg)
            for col in range(n3):
                acc = 0.0
                for j in range(m):
                    acc = _fma(c[j], Gc[j, col], acc)
                acc2 = 0.0
                for j in range(m):
                    acc2 = _fma(sn[j], Gs[j, col], acc2)
                acc += acc2
                QVA[s, col] = acc + off[col]
    elif kind == GAIT_SINUSOID:
        amp, w, ph = B[g:g + m], B[g + m:g + 2 * m], B[g + 2 * m:g + 3 * m]
        offset = B[g + 3 * m]
        for s in range(S + 1):
            ts = times[s]
            x = 0.0
            dx = 0.0
            ddx = 0.0
            for k in range(m):
                arg = w[k] * ts + ph[k]
                sk, ck = math.sin(arg), math.cos(arg)
                x += amp[k] * sk
                dx += amp[k] * w[k] * ck
                ddx -= amp[k] * w[k] * w[k] * sk
            QVA[s, 0] = offset + x
            QVA[s, 1] = dx
            QVA[s, 2] = ddx
    elif kind == GAIT_STANDING:
        for s in range(S + 1):
            for j in range(n):
                QVA[s, j] = B[g + j]
                QVA[s, n + j] = 0.0
                QVA[s, 2 * n + j] = 0.0
    return 0


@njit(**_OPTS)
def _views(B, I):  # noqa: ANN001, ANN202
    """(P, S3, MATS, SC, QVA, D, noise) as views of the flat buffer B."""
    n, S, kd = I[I_N], I[I_S], I[I_KD]
    P = B[I[O_P]:I[O_P] + N_ROWS * n].reshape((N_ROWS, n))
    S3 = B[I[O_S3]:I[O_S3] + (S + 1) * 4 * n].reshape((S + 1, 4, n))
    MATS = B[I[O_MATS]:I[O_MATS] + 5 * n * n].reshape((5, n, n))
    SC = B[I[O_SC]:I[O_SC] + N_SC]
    QVA = B[I[O_QVA]:I[O_QVA] + (S + 1) * 3 * n].reshape((S + 1, 3 * n))
    D = B[I[O_D]:I[O_D] + 6 * kd * n].reshape((6, kd, n))
    noise = B[I[O_NOISE]:I[O_D]]
    return P, S3, MATS, SC, QVA, D, noise


@njit(**_OPTS)
def _npmax(a: float, b: float) -> float:
    return a if (a >= b or a != a) else b


@njit(**_OPTS)
def _npmin(a: float, b: float) -> float:
    return a if (a <= b or a != a) else b


@njit(**_OPTS)
def _substep_force(P, S3, MATS, I, SC, s):  # noqa: ANN001, ANN202
    """τ = BF[s] − (B K A q + B C A q̇) + τ_stop − τ_passive into P[TAU] (Plant._advance)."""
    n = I[I_N]
    BKA, BCA = MATS[3], MATS[4]
    q, v, tau = P[Q], P[V], P[TAU]
    for i in range(n):
        a = 0.0
        for j in range(n):
            a += BKA[i, j] * q[j]
        b = 0.0
        for j in range(n):
            b += BCA[i, j] * v[j]
        tau[i] = S3[s, 1, i] - (a + b)
    contact = False
    for i in range(n):
        pen = _npmin(_npmax(q[i], P[LO, i]), P[HI, i]) - q[i]
        P[PEN, i] = pen
        contact = contact or pen != 0.0
    if contact:
        k = SC[S_KSTOP]
        for i in range(n):
            pen = P[PEN, i]
            o = pen * k
            o -= P[C_STOP, i] * v[i] if pen != 0.0 else 0.0
            if pen > 0.0:
                o = _npmax(o, 0.0)
            elif pen < 0.0:
                o = _npmin(o, 0.0)
            else:
                o = 0.0
            tau[i] += o
    if I[I_HAS_PASSIVE] != 0:
        for i in range(n):
            tau[i] -= P[PASS_K, i] * q[i] + P[PASS_C, i] * v[i]
    return 0


@njit(_SIG_BEGIN, **_OPTS)
def begin(B, I, u_set, t0):  # noqa: ANN001, ANN201
    """Setpoints held (clamped to ±limit, ActuatorDynamics.set_setpoint; only with the
    actuators), the user's motion at the substep times from t0 (a compiled profile; else the
    caller wrote QVA), user cuff terms per substep time, actuators over the period, τ of the
    first substep. Returns 1, changing nothing, for a non-finite setpoint (the caller raises as
    the generic check does), else 0. QVA: [q0 | q̇0 | q̈0] per time."""
    P, S3, MATS, SC, QVA, D, noise = _views(B, I)
    n, S = I[I_N], I[I_S]
    if I[I_USE_ACT] != 0:
        tot = 0.0
        for i in range(n):
            tot += u_set[i]
        if not math.isfinite(tot):
            return 1
        for i in range(n):
            P[ACT_U, i] = _npmin(_npmax(u_set[i], -P[ACT_LIMIT, i]), P[ACT_LIMIT, i])
    if I[I_GAIT_KIND] != GAIT_PY:
        _gait(B, I, QVA, t0, SC[S_H])
    KA, CA, BT = MATS[0], MATS[1], MATS[2]
    for s in range(S + 1):
        for i in range(n):
            a = 0.0
            for j in range(n):
                a += QVA[s, j] * KA[i, j]
            b = 0.0
            for j in range(n):
                b += QVA[s, n + j] * CA[i, j]
            S3[s, 0, i] = a + b                                   # FU
        for i in range(n):
            c = 0.0
            for j in range(n):
                c += S3[s, 0, j] * BT[j, i]
            S3[s, 1, i] = c                                       # BF = FU Bᵀ
    if I[I_USE_ACT] != 0:
        # update_moment_arms (cylinders; motors keep r = 1)
        for i in range(n):
            if P[ARM_CYL, i] != 0.0:
                qi = P[Q, i]
                c, s_ = math.cos(qi), math.sin(qi)
                bx, bz, ax, az = P[ARM_BX, i], P[ARM_BZ, i], P[ARM_AX, i], P[ARM_AZ, i]
                x, z = c * bx + s_ * bz, -s_ * bx + c * bz
                P[ACT_R, i] = (x * az - z * ax) / math.hypot(x - ax, z - az)
        y, u = P[ACT_Y], P[ACT_U]
        within = True
        for i in range(n):
            dy = u[i] - y[i]
            P[TMP, i] = dy
            if not (abs(dy) * P[ACT_GAIN, i] <= P[ACT_MAXSTEP, i]):
                within = False
        if within:
            for s in range(S):
                for i in range(n):
                    S3[s, 2, i] = u[i] - S3[s, 3, i] * P[TMP, i]
        else:
            for s in range(S):
                for i in range(n):
                    dy = (u[i] - y[i]) * P[ACT_GAIN, i]
                    dy = _npmin(dy, P[ACT_MAXSTEP, i])
                    dy = _npmax(dy, -P[ACT_MAXSTEP, i])
                    y[i] += dy
                    S3[s, 2, i] = y[i]
        for i in range(n):
            y[i] = S3[S - 1, 2, i]
        for s in range(S):
            for i in range(n):
                S3[s, 2, i] *= P[ACT_R, i]
                S3[s, 1, i] += S3[s, 2, i]
        for i in range(n):
            P[TAU_ACT, i] = S3[S - 1, 2, i]
    else:
        for s in range(S):
            for i in range(n):
                S3[s, 1, i] += P[TAU_HOLD, i]
        for i in range(n):
            P[TAU_ACT, i] = P[TAU_HOLD, i]
    _substep_force(P, S3, MATS, I, SC, 0)
    return 0


@njit(**_OPTS)
def _quantise(x: float, step: float) -> float:
    if step > 0.0:
        return np.rint(x / step) * step
    return x


@njit(**_OPTS)
def _put(buf, head, k, row, started):  # noqa: ANN001, ANN202
    """_Delay.push / fill; returns the new head."""
    if started:
        head = (head + 1) % (k + 1)
        for i in range(row.shape[0]):
            buf[head, i] = row[i]
        return head
    for r in range(k + 1):
        for i in range(row.shape[0]):
            buf[r, i] = row[i]
    return 0


@njit(_SIG_SAMPLE, **_OPTS)
def sample(B, I):  # noqa: ANN001, ANN201
    """SensorModel.sample then SensorModel.read into rows M_*. D: the delay lines
    (6, K + 1, n), rows q, q̇ (encoder latency), q0, q̇0, q̈0 (IMU), f (cuff). noise: the
    sample's draws of the noisy channels in the order q̇, q0, q̇0, q̈0, f."""
    P, S3, MATS, SC, QVA, D, noise = _views(B, I)
    n = I[I_N]
    started = I[I_STARTED] != 0
    x = P[SG]
    on = I[I_SIGMA_ON]
    ek, ik, ck = I[I_ENC_K], I[I_IMU_K], I[I_CUFF_K]
    for i in range(n):
        x[i] = _quantise(P[Q, i], SC[S_ENC_RES])
    eh = _put(D[0], I[I_ENC_H], ek, x, started)
    ko = 0
    ih = I[I_IMU_H]
    nih = ih
    for c in range(4):
        src = (V, Q0, V0, A0)[c]
        sg = SC[(S_SIG_V, S_SIG_Q0, S_SIG_V0, S_SIG_A0)[c]]
        noisy = (on >> c) & 1
        for i in range(n):
            x[i] = P[src, i] + noise[ko + i] * sg if noisy else P[src, i]
        if noisy:
            ko += n
        if c == 0:
            for i in range(n):
                x[i] = _quantise(x[i], SC[S_VEL_RES])
            _put(D[1], I[I_ENC_H], ek, x, started)
        else:
            nih = _put(D[1 + c], ih, ik, x, started)
    noisy = (on >> 4) & 1
    for i in range(n):
        x[i] = P[F, i] + noise[ko + i] * SC[S_SIG_F] if noisy else P[F, i]
        x[i] += P[BIAS, i]
    ch = _put(D[5], I[I_CUFF_H], ck, x, started)
    I[I_ENC_H], I[I_IMU_H], I[I_CUFF_H] = eh, nih, ch
    I[I_STARTED] = 1
    # read: with k + 1 slots the slot after the newest holds the sample k steps old
    re, ri, rc = (eh + 1) % (ek + 1), (nih + 1) % (ik + 1), (ch + 1) % (ck + 1)
    for i in range(n):
        P[M_Q, i] = D[0, re, i]
        P[M_V, i] = D[1, re, i]
        P[M_Q0, i] = D[2, ri, i]
        P[M_V0, i] = D[3, ri, i]
        P[M_A0, i] = D[4, ri, i]
        P[M_F, i] = D[5, rc, i]
    return 0


@njit(_SIG_END, **_OPTS)
def end(B, I):  # noqa: ANN001, ANN201
    """End of the period: the user's motion at t + dt, the cuff moments, the sensors' sample
    (noise drawn by the caller from the plant's Generator, in SensorModel's channel order) and
    the delayed measurement into rows M_*. D: the delay lines (6, K + 1, n)."""
    P, S3, MATS, SC, QVA, D, noise = _views(B, I)
    n, S = I[I_N], I[I_S]
    KA, CA = MATS[0], MATS[1]
    q, v, f = P[Q], P[V], P[F]
    for j in range(n):
        P[Q0, j] = QVA[S, j]
        P[V0, j] = QVA[S, n + j]
        P[A0, j] = QVA[S, 2 * n + j]
    for i in range(n):
        a = 0.0
        for j in range(n):
            a += KA[i, j] * q[j]
        b = 0.0
        for j in range(n):
            b += CA[i, j] * v[j]
        f[i] = S3[S, 0, i] - (a + b)
    sample(B, I)
    return 0


@njit(_SIG_SUB, **_OPTS)
def substep(B, I, a, s):  # noqa: ANN001, ANN201
    """Semi-implicit Euler with the ABA result a of substep s (v⁺ = v + h a, q⁺ = q + h v⁺),
    then τ of substep s + 1 if there is one, else the period's `end` (one call fewer per
    period: the caller draws the sensor noise before the substeps)."""
    P, S3, MATS, SC, QVA, D, noise = _views(B, I)
    n, h = I[I_N], SC[S_H]
    q, v = P[Q], P[V]
    for i in range(n):
        v[i] += a[i] * h
    for i in range(n):
        q[i] += v[i] * h
    for i in range(n):
        P[A, i] = a[i]
    if s + 1 < I[I_S]:
        _substep_force(P, S3, MATS, I, SC, s + 1)
    else:
        end(B, I)
    return 0
