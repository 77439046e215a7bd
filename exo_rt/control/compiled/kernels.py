"""numba kernels of one control period: the arithmetic of `ControlPipeline.step` outside Pinocchio.

Importing this module compiles the kernels (explicit signatures, `cache=True`: the first import
on a machine compiles and writes the cache, later imports load it), so it is imported only by
`exo_rt.control.compiled.warm_up()` and by a compiled `ControlPipeline` at construction, never
inside a control cycle.

State layout (built by `exo_rt.control.compiled.engine`): per-joint vectors are the rows of one
(rows, n) float64 array `R` (indices below), everything else lives in one flat float64 array `F`
at offsets stored in the int64 array `I` (which also holds the modes, counters and flags), and
the limiter's flags are the rows of one (4, n) bool array `FL`. Every operation mirrors the
generic numpy code it replaces (`exo_rt.control.*`) operation by operation, elementwise results
are bit for bit the same; sums (matrix products, the 4x4 inverse) are explicit loops whose
summation order differs from BLAS/LAPACK, so those agree to rounding (tests/test_compiled_control.py).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# --- rows of R (n-vectors) ---------------------------------------------------------------------
X_Q, X_V, X_A, X_Q0, X_V0, X_A0, X_F = 0, 1, 2, 3, 4, 5, 6           # staged inputs (eq. 5, 7)
QD, VD, AD = 7, 8, 9                                                  # desired motion
E, ED, E0, ED0 = 10, 11, 12, 13
DEL, DELD, DELDD, FPREV = 14, 15, 16, 17                              # eq. 5 state
TAU, EPS, TA, RARM, UDES, UAPP, DRIVEY = 18, 19, 20, 21, 22, 23, 24
BF, BR, KCE, SV = 25, 26, 27, 28                                      # B f, bracket, K_c e, s
EST_V, EST_A, EST_QP, EST_U, EST_X, EST_XD = 29, 30, 31, 32, 33, 34  # estimator
UM_X, UM_XP, UM_Z = 35, 38, 41                                        # user filter (3 rows each)
LIM_U, LIM_TW = 44, 45                                                # limiter desired, wall τ
INV_MD, CD, KD, CN, KN, MD = 46, 47, 48, 49, 50, 51                  # impedance parameters
GEN_PHX0, GEN_PHX1, GEN_PHD0, GEN_PHD1, GEN_G0, GEN_G1 = 52, 53, 54, 55, 56, 57
LAG_KEEP, LAG_MEAN, LIMIT, MAXSTEP, INNER_LO, INNER_HI = 58, 59, 60, 61, 62, 63
ARM_AX, ARM_AZ, ARM_BX, ARM_BZ, ARM_MOTOR = 64, 65, 66, 67, 68
PASS_K, PASS_C, TMP, TMP2 = 69, 70, 71, 72
UHIST = 73                                                            # ring of D rows
N_FIXED_ROWS = 73

# --- I: sizes, modes, counters, offsets into F --------------------------------------------------
I_N, I_NP, I_KIND, I_CHECK = 0, 1, 2, 3
I_EST_MODE, I_EST_USEV, I_EST_STARTED = 4, 5, 6
I_UM_ON, I_UM_STARTED, I_LAG_ON, I_D, I_UPOS = 7, 8, 9, 10, 11
I_SAFE, I_SWAPPED, I_FORGET, I_INFO_FORGET, I_PROJECT, I_PMETRIC, I_RESET_ON = 12, 13, 14, 15, 16, 17, 18
I_EPS_APPLIED, I_PSYM, I_FILTER_ON = 19, 20, 21
I_FROZEN, I_FROZEN_COUNT, I_PROJECTED, I_DIVERGED, I_RESETS, I_HELD = 22, 23, 24, 25, 26, 27
I_NF_DIRTY, I_WALL_DIRTY, I_APPLIED_FINITE, I_P_CHANGED, I_HOLD = 28, 29, 30, 31, 32
I_LOAD_COL0, I_HAS_PASSIVE, I_B_IDENTITY = 33, 34, 35
# offsets into F
O_B, O_UMF, O_UMK, O_UMG = 36, 37, 38, 39
O_PHAT, O_H, O_P, O_GOOD, O_INFO, O_P0, O_BP0, O_H0 = 40, 41, 42, 43, 44, 45, 46, 47
O_FX, O_FXD, O_FOUT, O_FU, O_W, O_PI, O_PIK, O_PLOAD, O_PSET = 48, 49, 50, 51, 52, 53, 54, 55, 56
O_WTW, O_SYM, O_WTE, O_DP, O_EPSF, O_SC, O_RHS, O_PHI, O_GDT, O_ABSE = (
    57, 58, 59, 60, 61, 62, 63, 64, 65, 66)
O_FPAR, O_EPAR = 67, 68
I_FRESH = 69
N_I = 70

# scalars at F[O_SC + k]
S_DT, S_INV_DT, S_KC, S_KEEP, S_INFO_KEEP, S_A_FAST, S_A_SLOW = 0, 1, 2, 3, 4, 5, 6
S_E2F, S_E2S, S_SINCE, S_RATIO, S_FLOOR, S_HOLDOFF, S_EBSQ = 7, 8, 9, 10, 11, 12, 13
S_PBOUND, S_EBOUND, S_DECAY, S_WK, S_WC, S_COND = 14, 15, 16, 17, 18, 19
N_SC = 20

KIND_NONE, KIND_PROPOSED, KIND_COMMON, KIND_ADAPTIVE, KIND_LUMENG = 0, 1, 2, 3, 4

# status codes of `pre` / `post`
ST_MODEL, ST_BAD_INPUT, ST_DONE, ST_MODEL_P, ST_SOLVE = 0, 1, 2, 3, 4

_SIG_PRE = ("int64(float64[:, ::1], float64[::1], int64[::1], boolean[:, ::1], float64[:], "
            "float64[:], float64[:], float64[:], float64[:], float64[:], int64, boolean)")
_SIG_POST = ("int64(float64[:, ::1], float64[::1], int64[::1], boolean[:, ::1], float64[:, :], "
             "float64[:], float64[:, :])")
_SIG_LM = "int64(float64[:, ::1], float64[::1], int64[::1], boolean[:, ::1], float64[:, :])"
_SIG_FIN = "int64(float64[:, ::1], float64[::1], int64[::1], boolean[:, ::1])"
_OPTS = dict(cache=True, nogil=True)


# --- elementary helpers (numpy's semantics) -------------------------------------------------------
@njit(cache=True, nogil=True)
def _npmax(a: float, b: float) -> float:
    """np.maximum: NaN propagates, a when a >= b."""
    return a if (a >= b or a != a) else b


@njit(cache=True, nogil=True)
def _npmin(a: float, b: float) -> float:
    """np.minimum: NaN propagates, a when a <= b."""
    return a if (a <= b or a != a) else b


@njit(cache=True, nogil=True)
def _seg(F, I, k, size):  # noqa: ANN001, ANN202
    o = I[k]
    return F[o:o + size]


@njit(cache=True, nogil=True)
def _mat(F, I, k, r, c):  # noqa: ANN001, ANN202
    o = I[k]
    return F[o:o + r * c].reshape((r, c))


@njit(cache=True, nogil=True)
def _finite_sum(a) -> bool:  # noqa: ANN001
    s = 0.0
    for x in a.ravel():
        s += x
    return math.isfinite(s)


# --- estimator, user filter, moment arms, drive model ---------------------------------------------
@njit(**_OPTS)
def _estimate(R, F, I, q, v, k):  # noqa: ANN001, ANN202
    """StateEstimator.step (modes "difference" and "filter") into rows X_Q, X_V, X_A."""
    n = I[I_N]
    sc = _seg(F, I, O_SC, N_SC)
    dt = sc[S_DT]
    started = I[I_EST_STARTED] != 0
    ev, ea, qp, u = R[EST_V], R[EST_A], R[EST_QP], R[EST_U]
    if I[I_EST_MODE] == 0:  # difference
        if I[I_EST_USEV] != 0:
            if started:
                f = sc[S_INV_DT] if k == 1 else sc[S_INV_DT] / k
                for i in range(n):
                    ea[i] = (v[i] - ev[i]) * f
            else:
                ea[:] = 0.0
                I[I_EST_STARTED] = 1
            for i in range(n):
                ev[i] = v[i]
        else:
            inv = 1.0 / (dt * k)
            for i in range(n):
                u[i] = (q[i] - qp[i]) * inv if started else 0.0
                qp[i] = q[i]
            for i in range(n):
                ea[i] = (u[i] - ev[i]) * inv if started else 0.0
                ev[i] = u[i]
            I[I_EST_STARTED] = 1
    else:  # second-order state-variable filter, ZOH
        if I[I_EST_USEV] != 0:
            for i in range(n):
                u[i] = v[i]
        else:
            inv = 1.0 / (dt * k)
            for i in range(n):
                u[i] = (q[i] - qp[i]) * inv if started else 0.0
        for i in range(n):
            qp[i] = q[i]
        ep = _seg(F, I, O_EPAR, 6)
        x, xd = R[EST_X], R[EST_XD]
        if not started:
            for i in range(n):
                x[i] = u[i]
                xd[i] = 0.0
            I[I_EST_STARTED] = 1
            steps = 1
        else:
            steps = k
        for _ in range(steps):
            for i in range(n):
                x0, x1 = x[i], xd[i]
                x[i] = (ep[0] * x0 + ep[2] * x1) + ep[4] * u[i]
                xd[i] = (ep[1] * x0 + ep[3] * x1) + ep[5] * u[i]
        for i in range(n):
            ev[i] = x[i]
            ea[i] = xd[i]
    xq, xv, xa = R[X_Q], R[X_V], R[X_A]
    for i in range(n):
        xq[i] = q[i]
        xv[i] = ev[i]
        xa[i] = ea[i]


@njit(**_OPTS)
def _user_motion(R, F, I, q0, v0, a0, k):  # noqa: ANN001, ANN202
    """UserMotionFilter.step (or the IMU samples as measured) into rows X_Q0 .. X_A0."""
    n = I[I_N]
    if I[I_UM_ON] == 0:
        for i in range(n):
            R[X_Q0, i] = q0[i]
            R[X_V0, i] = v0[i]
            R[X_A0, i] = a0[i]
        return
    Fm, K, G = _mat(F, I, O_UMF, 3, 3), _mat(F, I, O_UMK, 3, 3), _mat(F, I, O_UMG, 3, 3)
    for i in range(n):
        R[UM_Z, i] = q0[i]
        R[UM_Z + 1, i] = v0[i]
        R[UM_Z + 2, i] = a0[i]
    if I[I_UM_STARTED] != 0:
        for j in range(n):
            for r in range(3):
                s = 0.0
                for c in range(3):
                    s += Fm[r, c] * R[UM_X + c, j]
                R[UM_XP + r, j] = s
        for _ in range(k - 1):
            for j in range(n):
                y0, y1, y2 = R[UM_XP, j], R[UM_XP + 1, j], R[UM_XP + 2, j]
                for r in range(3):
                    R[UM_XP + r, j] = (Fm[r, 0] * y0 + Fm[r, 1] * y1) + Fm[r, 2] * y2
        for j in range(n):
            z0 = R[UM_Z, j] - R[UM_XP, j]
            z1 = R[UM_Z + 1, j] - R[UM_XP + 1, j]
            z2 = R[UM_Z + 2, j] - R[UM_XP + 2, j]
            for r in range(3):
                R[UM_X + r, j] = ((K[r, 0] * z0 + K[r, 1] * z1) + K[r, 2] * z2) + R[UM_XP + r, j]
    else:
        for r in range(3):
            for j in range(n):
                R[UM_X + r, j] = R[UM_Z + r, j]
        I[I_UM_STARTED] = 1
    for j in range(n):
        x0, x1, x2 = R[UM_X, j], R[UM_X + 1, j], R[UM_X + 2, j]
        for r in range(3):
            R[X_Q0 + r, j] = (G[r, 0] * x0 + G[r, 1] * x1) + G[r, 2] * x2


@njit(cache=True, nogil=True)
def _moment_arms(R, n):  # noqa: ANN001, ANN202
    """MomentArms.compute into row RARM (same operations, exo_rt.model.actuators)."""
    q = R[X_Q]
    for i in range(n):
        if R[ARM_MOTOR, i] != 0.0:
            R[RARM, i] = 1.0
            continue
        c, s = math.cos(q[i]), math.sin(q[i])
        bx, bz, ax, az = R[ARM_BX, i], R[ARM_BZ, i], R[ARM_AX, i], R[ARM_AZ, i]
        x = c * bx + s * bz
        z = c * bz + s * (-bx)
        num = x * az + z * (-ax)
        R[RARM, i] = num / math.hypot(x - ax, z - az)


@njit(cache=True, nogil=True)
def _advance_applied(R, I, n, k):  # noqa: ANN001, ANN202
    """ControlPipeline._advance_applied: push k held periods, return the row index of the mean
    output delay_samples periods before the last one."""
    D = I[I_D]
    u, y = R[UAPP], R[DRIVEY]
    pos = I[I_UPOS]
    for _ in range(k):
        row = R[UHIST + pos]
        if I[I_LAG_ON] != 0:
            for i in range(n):
                d = y[i] - u[i]
                row[i] = d * R[LAG_MEAN, i] + u[i]
                y[i] = u[i] + d * R[LAG_KEEP, i]
        else:
            for i in range(n):
                row[i] = u[i]
        pos = (pos + 1) % D
    I[I_UPOS] = pos
    return UHIST + pos


# --- eq. 5 and the laws' common part ---------------------------------------------------------------
@njit(cache=True, nogil=True)
def _gen_advance(R, n, frow):  # noqa: ANN001, ANN202
    """SecondOrderBank.advance of the impedance generator with f = R[frow] held."""
    for i in range(n):
        x0, x1, f = R[DEL, i], R[DELD, i], R[frow, i]
        R[DEL, i] = (R[GEN_PHX0, i] * x0 + R[GEN_PHD0, i] * x1) + R[GEN_G0, i] * f
        R[DELD, i] = (R[GEN_PHX1, i] * x0 + R[GEN_PHD1, i] * x1) + R[GEN_G1, i] * f


@njit(cache=True, nogil=True)
def _matvec(M, x, out, n):  # noqa: ANN001, ANN202
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += M[i, j] * x[j]
        out[i] = s


@njit(cache=True, nogil=True)
def _inside(R, n) -> bool:  # noqa: ANN001
    ok = True
    for i in range(n):
        q = R[X_Q, i]
        if not (q >= R[INNER_LO, i] and q <= R[INNER_HI, i]):
            ok = False
    return ok


@njit(cache=True, nogil=True)
def _limit(R, F, I, FL, n):  # noqa: ANN001, ANN202
    """CommandLimiter.step (module exo_rt.control.limits): finiteness, walls, limits, rate."""
    ud, u, app = R[UDES], R[LIM_U], R[UAPP]
    lim, ms = R[LIMIT], R[MAXSTEP]
    nonf, wall, sat, rate = FL[0], FL[1], FL[2], FL[3]
    sc = _seg(F, I, O_SC, N_SC)
    inside = _inside(R, n)
    if I[I_APPLIED_FINITE] != 0 and _finite_sum(ud) and inside:
        if I[I_NF_DIRTY] != 0:
            nonf[:] = False
            I[I_NF_DIRTY] = 0
        if I[I_WALL_DIRTY] != 0:
            wall[:] = False
            R[LIM_TW, :] = 0.0
            I[I_WALL_DIRTY] = 0
        for i in range(n):
            x = _npmin(_npmax(ud[i], -lim[i]), lim[i])
            u[i] = x
            sat[i] = x != ud[i]
            lo = app[i] - ms[i]
            hi = app[i] + ms[i]
            y = _npmin(_npmax(x, lo), hi)
            app[i] = y
            rate[i] = y != x
        return
    for i in range(n):
        u[i] = ud[i]
    if _finite_sum(u):
        if I[I_NF_DIRTY] != 0:
            nonf[:] = False
            I[I_NF_DIRTY] = 0
    else:
        for i in range(n):
            bad = not math.isfinite(u[i])
            nonf[i] = bad
            if bad:
                u[i] = app[i] * sc[S_DECAY]
        I[I_NF_DIRTY] = 1
    # walls
    if inside:
        if I[I_WALL_DIRTY] != 0:
            wall[:] = False
            R[LIM_TW, :] = 0.0
            I[I_WALL_DIRTY] = 0
    else:
        I[I_WALL_DIRTY] = 1
        tw = R[LIM_TW]
        anyw = False
        for i in range(n):
            q = R[X_Q, i]
            pen = _npmax(R[INNER_LO, i] - q, 0.0) + _npmin(R[INNER_HI, i] - q, 0.0)
            R[TMP, i] = pen
            wall[i] = pen != 0.0
            anyw = anyw or wall[i]
        if not anyw:
            tw[:] = 0.0
        else:
            for i in range(n):
                pen = R[TMP, i]
                t = pen * sc[S_WK]
                t -= R[X_V, i] * sc[S_WC]
                t = _npmax(t, 0.0) if pen > 0 else _npmin(t, 0.0)
                t *= 1.0 if wall[i] else 0.0
                tw[i] = t
                u[i] += t / R[RARM, i]
    fin = 0.0
    for i in range(n):
        sat[i] = abs(u[i]) > lim[i]
        x = _npmin(_npmax(u[i], -lim[i]), lim[i])
        u[i] = x
        lo = app[i] - ms[i]
        hi = app[i] + ms[i]
        rate[i] = (x < lo) or (x > hi)
        y = _npmin(_npmax(x, lo), hi)
        app[i] = y
        fin += y
    I[I_APPLIED_FINITE] = 1 if math.isfinite(fin) else 0


@njit(_SIG_FIN, **_OPTS)
def finish(R, F, I, FL):  # noqa: ANN001, ANN201
    """u = τ / r(q) (NaN if τ is not finite), then CommandLimiter.step."""
    n = I[I_N]
    tau, r, ud = R[TAU], R[RARM], R[UDES]
    if _finite_sum(tau):
        for i in range(n):
            ud[i] = tau[i] / r[i]
    else:
        ud[:] = np.nan
    _limit(R, F, I, FL, n)
    return ST_DONE


@njit(_SIG_PRE, **_OPTS)
def pre(R, F, I, FL, q, v, f, q0, v0, a0, k, fresh):  # noqa: ANN001, ANN201
    """Everything of one period up to the model terms: estimator, user filter, r(q), τ_applied,
    input staging and check, eq. 5 (with the catch-up of a late sample), e, e0, the eq. 7
    bracket, and p for the model (pi = P p + pi_known). Returns ST_MODEL (call Pinocchio, then
    `post`), ST_MODEL_P (the same, the load inertia changed), ST_DONE (`finish` already ran:
    no model needed), ST_BAD_INPUT (let the generic check raise)."""
    n = I[I_N]
    _estimate(R, F, I, q, v, k)
    _user_motion(R, F, I, q0, v0, a0, k)
    for i in range(n):
        R[X_F, i] = f[i]
    _moment_arms(R, n)
    hrow = _advance_applied(R, I, n, k)
    sat = False
    for i in range(n):
        R[TA, i] = R[RARM, i] * R[hrow, i]
        sat = sat or FL[2, i]
    I[I_HOLD] = 1 if sat else 0
    I[I_FRESH] = 1 if fresh else 0
    if I[I_CHECK] != 0:
        for r in range(7):
            s = 0.0
            for i in range(n):
                s += R[r, i]
            if not math.isfinite(s):
                return ST_BAD_INPUT
    # eq. 5: late sample → k − 1 more periods with the last f held
    for _ in range(k - 1):
        _gen_advance(R, n, FPREV)
    for i in range(n):
        dd = R[X_F, i] - R[CD, i] * R[DELD, i]
        dd -= R[KD, i] * R[DEL, i]
        dd *= R[INV_MD, i]
        R[DELDD, i] = dd
        R[QD, i] = R[X_Q0, i] + R[DEL, i]
        R[VD, i] = R[X_V0, i] + R[DELD, i]
        R[AD, i] = R[X_A0, i] + dd
        R[FPREV, i] = R[X_F, i]
    _gen_advance(R, n, X_F)
    for i in range(n):
        R[E, i] = R[X_Q, i] - R[QD, i]
        R[ED, i] = R[X_V, i] - R[VD, i]
        R[E0, i] = R[X_Q, i] - R[X_Q0, i]
        R[ED0, i] = R[X_V, i] - R[X_V0, i]
    kind = I[I_KIND]
    if kind == KIND_NONE:
        R[TAU, :] = 0.0
        finish(R, F, I, FL)
        return ST_DONE
    np_ = I[I_NP]
    phat = _seg(F, I, O_PHAT, np_)
    if kind == KIND_ADAPTIVE or kind == KIND_LUMENG:
        if not _finite_sum(phat):
            # AdaptiveLaw._estimate_unusable: NaN torques, `diverged`
            R[TAU, :] = np.nan
            R[EPS, :] = np.nan
            I[I_DIVERGED] = 1
            if kind == KIND_LUMENG:
                F[I[O_SC] + S_COND] = np.nan
            finish(R, F, I, FL)
            return ST_DONE
    # B f (B constant: RobotModel.cuff_map_is_constant)
    if I[I_B_IDENTITY] != 0:
        for i in range(n):
            R[BF, i] = R[X_F, i]
    else:
        B = _mat(F, I, O_B, n, n)
        _matvec(B, R[X_F], R[BF], n)
    if kind == KIND_COMMON:
        for i in range(n):
            t1 = R[CD, i] * R[ED, i]
            t1 += R[KD, i] * R[E, i]
            t1 += R[BF, i]
            t1 *= R[INV_MD, i]
            R[BR, i] = R[AD, i] - t1
    else:
        for i in range(n):
            t1 = R[CD, i] * R[ED0, i] + R[KD, i] * R[E0, i]
            t1 -= R[X_F, i]
            t1 *= R[INV_MD, i]
            R[BR, i] = R[X_A0, i] - t1
    if np_ == 0 or kind == KIND_PROPOSED or kind == KIND_COMMON:
        return ST_MODEL
    # the model's load p̂: pi = P p̂ + pi_known (RobotModel._load_inertia), only when p̂ changed
    pset = _seg(F, I, O_PSET, np_)
    same = True
    for j in range(np_):
        if phat[j] != pset[j] or (phat[j] == 0.0 and math.copysign(1.0, phat[j]) != math.copysign(1.0, pset[j])):
            same = False
    if same and I[I_P_CHANGED] == 0:
        return ST_MODEL
    P = _mat(F, I, O_PLOAD, 10, np_)
    pi = _seg(F, I, O_PI, 10)
    pik = _seg(F, I, O_PIK, 10)
    for r in range(10):
        s = 0.0
        for j in range(np_):
            s += P[r, j] * phat[j]
        pi[r] = s + pik[r]
    for j in range(np_):
        pset[j] = phat[j]
    I[I_P_CHANGED] = 0
    return ST_MODEL_P


# --- after the model: τ, ε, the adaptation, setpoints, limiter ------------------------------------
@njit(cache=True, nogil=True)
def _tau(R, M, h, n):  # noqa: ANN001, ANN202
    """τ = M r − B f + h (eq. 7 / 12 form); passive joint terms are part of h."""
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += M[i, j] * R[BR, j]
        hi = h[i]
        if R[PASS_K, i] != 0.0 or R[PASS_C, i] != 0.0:
            hi = hi + (R[PASS_K, i] * R[X_Q, i] + R[PASS_C, i] * R[X_V, i])
        R[TMP2, i] = hi
        R[TAU, i] = (s - R[BF, i]) + hi


@njit(cache=True, nogil=True)
def _eps(R, F, I, M, n, applied):  # noqa: ANN001, ANN202
    """ε (AdaptiveLaw._eps): "applied" M̂ q̈ + ĥ − τ_applied − B f, or eq. 18."""
    kc = F[I[O_SC] + S_KC]
    for i in range(n):
        R[KCE, i] = kc * R[E, i]
        R[TAU, i] -= R[KCE, i]
    if applied and _finite_sum(R[TA]):
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += M[i, j] * R[X_A, j]
            R[EPS, i] = ((s + R[TMP2, i]) - R[TA, i]) - R[BF, i]
        return
    for i in range(n):
        s = R[X_A, i] - R[AD, i]
        s += R[CN, i] * R[ED, i]
        s += R[KN, i] * R[E, i]
        R[SV, i] = s
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += M[i, j] * R[SV, j]
        R[EPS, i] = s + R[KCE, i]


@njit(cache=True, nogil=True)
def _regressor(F, I, reg, n, np_):  # noqa: ANN001, ANN202
    """W = reg[:, load body columns] · LoadSpec.P into F[O_W] (n, n_p)."""
    W = _mat(F, I, O_W, n, np_)
    P = _mat(F, I, O_PLOAD, 10, np_)
    c0 = I[I_LOAD_COL0]
    for i in range(n):
        for j in range(np_):
            s = 0.0
            for r in range(10):
                s += reg[i, c0 + r] * P[r, j]
            W[i, j] = s
    return W


@njit(cache=True, nogil=True)
def _filter_step(F, I, R, inrow, W, wp, n, np_, diff):  # noqa: ANN001, ANN202
    """RegressorFilter.step / step_difference: the output is the state before the advance
    (F[O_FOUT], (n, n_p + 1): [ε_f or u_f | W_f]); the input is [ε (− W p̂) | W]."""
    X = _mat(F, I, O_FX, n, np_ + 1)
    XD = _mat(F, I, O_FXD, n, np_ + 1)
    OUT = _mat(F, I, O_FOUT, n, np_ + 1)
    fp = _seg(F, I, O_FPAR, 6)
    for i in range(n):
        for c in range(np_ + 1):
            OUT[i, c] = X[i, c]
        for c in range(np_ + 1):
            if c == 0:
                u = R[inrow, i] - wp[i] if diff else R[inrow, i]
            else:
                u = W[i, c - 1]
            x0, x1 = X[i, c], XD[i, c]
            X[i, c] = (fp[0] * x0 + fp[2] * x1) + fp[4] * u
            XD[i, c] = (fp[1] * x0 + fp[3] * x1) + fp[5] * u
    return OUT


@njit(cache=True, nogil=True)
def _finite2(a, b) -> bool:  # noqa: ANN001
    s = 0.0
    for x in a.ravel():
        s += x
    for x in b.ravel():
        s += x
    return math.isfinite(s)


@njit(cache=True, nogil=True)
def _revert(F, I, np_):  # noqa: ANN001, ANN202
    k = np_ + 2 * np_ * np_
    o, g = I[O_PHAT], I[O_GOOD]
    for j in range(k):
        F[o + j] = F[g + j]
    I[I_FROZEN] = 1
    I[I_FROZEN_COUNT] += 1


@njit(cache=True, nogil=True)
def _project_physical(p) -> bool:  # noqa: ANN001
    """adaptation.project_physical, the same float operations."""
    changed = False
    m, j, c, s = p[0], p[1], p[2], p[3]
    if j < 0.0:
        p[1] = 0.0
        changed = True
    t = (m + s) * 0.7071067811865476
    x = (m - s) * 0.7071067811865476
    y = c * 1.4142135623730951
    r = math.hypot(x, y)
    if r <= t + 1e-12 * max(1.0, abs(t)):
        return changed
    if r <= -t:
        p[0] = 0.0
        p[2] = 0.0
        p[3] = 0.0
        return True
    alpha = 0.5 * (t + r)
    x *= alpha / r
    y *= alpha / r
    p[0] = (alpha + x) * 0.7071067811865476
    p[3] = (alpha - x) * 0.7071067811865476
    p[2] = y * 0.7071067811865476
    return True


@njit(cache=True, nogil=True)
def _inv_into(P, out, work, k) -> bool:  # noqa: ANN001
    """out = P⁻¹ by LU with partial pivoting (the LAPACK gesv algorithm, unblocked); False
    when P is exactly singular or not finite."""
    for i in range(k):
        for j in range(k):
            work[i, j] = P[i, j]
            out[i, j] = 1.0 if i == j else 0.0
    for c in range(k):
        piv, best = c, abs(work[c, c])
        for r in range(c + 1, k):
            if abs(work[r, c]) > best:
                piv, best = r, abs(work[r, c])
        if not (best > 0.0) or not math.isfinite(best):
            return False
        if piv != c:
            for j in range(k):
                work[c, j], work[piv, j] = work[piv, j], work[c, j]
                out[c, j], out[piv, j] = out[piv, j], out[c, j]
        d = work[c, c]
        for r in range(c + 1, k):
            l = work[r, c] / d
            work[r, c] = l
            for j in range(c + 1, k):
                work[r, j] -= l * work[c, j]
            for j in range(k):
                out[r, j] -= l * out[c, j]
    for col in range(k):
        for r in range(k - 1, -1, -1):
            s = out[r, col]
            for j in range(r + 1, k):
                s -= work[r, j] * out[j, col]
            out[r, col] = s / work[r, r]
    return True


@njit(cache=True, nogil=True)
def _ls_update(R, F, I, epsf, Wf, n, np_, from_filter) -> int:  # noqa: ANN001
    """LSAdaptation._update (information form of eq. 27 with the safeguards)."""
    sc = _seg(F, I, O_SC, N_SC)
    dt = sc[S_DT]
    safe = I[I_SAFE] != 0
    I[I_FROZEN] = 0
    I[I_PROJECTED] = 0
    if safe:
        if from_filter:
            ok = _finite2(epsf, _mat(F, I, O_FOUT, n, np_ + 1))
        else:
            ok = _finite2(epsf, Wf)
        if not ok:
            _revert(F, I, np_)
            return 0
    p = _seg(F, I, O_PHAT, np_)
    H = _mat(F, I, O_H, np_, np_)
    P = _mat(F, I, O_P, np_, np_)
    e2 = np.nan
    if I[I_RESET_ON] != 0:
        e2 = 0.0
        for i in range(n):
            e2 += epsf[i] * epsf[i]
        sc[S_E2F] += sc[S_A_FAST] * (e2 - sc[S_E2F])
        sc[S_E2S] += sc[S_A_SLOW] * (e2 - sc[S_E2S])
        sc[S_SINCE] += dt
        if sc[S_SINCE] >= sc[S_HOLDOFF] and sc[S_E2F] > sc[S_RATIO] * sc[S_E2S] + sc[S_FLOOR]:
            P0 = _mat(F, I, O_P0, np_, np_)
            for a in range(np_):
                for b in range(np_):
                    P[a, b] = P0[a, b]
            I[I_RESETS] += 1
            sc[S_SINCE] = 0.0
    wtw = _mat(F, I, O_WTW, np_, np_)
    for a in range(np_):
        for b in range(a, np_):
            s = 0.0
            for i in range(n):
                s += Wf[i, a] * Wf[i, b]
            wtw[a, b] = s * dt
            wtw[b, a] = wtw[a, b]
    info = _mat(F, I, O_INFO, np_, np_)
    bP0 = _mat(F, I, O_BP0, np_, np_)
    for a in range(np_):
        for b in range(np_):
            if I[I_INFO_FORGET] != 0:
                info[a, b] *= sc[S_INFO_KEEP]
            info[a, b] += wtw[a, b]
            if I[I_FORGET] != 0:
                P[a, b] *= sc[S_KEEP]
                P[a, b] += bP0[a, b]
            P[a, b] += wtw[a, b]
    sym = _mat(F, I, O_SYM, np_, np_)
    if not (from_filter and I[I_PSYM] != 0):
        for a in range(np_):
            for b in range(np_):
                sym[a, b] = P[a, b] + P[b, a]
        for a in range(np_):
            for b in range(np_):
                P[a, b] = sym[a, b] * 0.5
    # H = P⁻¹, symmetrised (rhs buffer as the inverse's scratch)
    inv = _mat(F, I, O_RHS, np_, np_)
    if not _inv_into(P, sym, inv, np_):
        return -1
    for a in range(np_):
        for b in range(np_):
            H[a, b] = (sym[a, b] + sym[b, a]) * 0.5
    wte = _seg(F, I, O_WTE, np_)
    for a in range(np_):
        s = 0.0
        for i in range(n):
            s += Wf[i, a] * epsf[i]
        wte[a] = s
    for a in range(np_):
        s = 0.0
        for b in range(np_):
            s += H[a, b] * wte[b]
        p[a] -= s * dt
    if safe:
        if I[I_PROJECT] != 0:
            if I[I_PMETRIC] != 0 and p[1] < 0.0:
                ratio = p[1] / H[1, 1]
                for a in range(np_):
                    p[a] -= H[a, 1] * ratio
                p[1] = 0.0
                I[I_PROJECTED] = 1
            if _project_physical(p):
                I[I_PROJECTED] = 1
        if not _finite2(p, H):
            _revert(F, I, np_)
            return 0
    kk = np_ + 2 * np_ * np_
    o, g = I[O_PHAT], I[O_GOOD]
    for j in range(kk):
        F[g + j] = F[o + j]
    # diverged: p̂ beyond p_bound (or non-finite), or max|ε_f| > eps_bound
    div = False
    amax = 0.0
    for a in range(np_):
        if not math.isfinite(p[a]):
            div = True
        amax = max(amax, abs(p[a]))
    if np_ > 0 and amax > sc[S_PBOUND]:
        div = True
    if not div and not (e2 < sc[S_EBSQ]):
        nan = False
        emax = 0.0
        for i in range(n):
            ae = abs(epsf[i])
            if ae != ae:
                nan = True
            emax = max(emax, ae)
        div = (not nan) and n > 0 and emax > sc[S_EBOUND]
    I[I_DIVERGED] = 1 if div else 0
    return 0


@njit(cache=True, nogil=True)
def _ls_step(R, F, I, W, n, np_) -> int:  # noqa: ANN001
    """LSAdaptation.step(ε, W, hold)."""
    safe = I[I_SAFE] != 0
    p = _seg(F, I, O_PHAT, np_)
    wp = R[TMP]
    eps = R[EPS]
    if I[I_HOLD] != 0 and safe:
        I[I_HELD] += 1
        if I[I_FILTER_ON] == 0 or not _finite2(eps, W):
            return 0
        if I[I_SWAPPED] != 0:
            for i in range(n):
                s = 0.0
                for j in range(np_):
                    s += W[i, j] * p[j]
                wp[i] = s
        _filter_step(F, I, R, EPS, W, wp, n, np_, I[I_SWAPPED] != 0)
        return 0
    if safe and not _finite2(eps, W):
        _revert(F, I, np_)
        return 0
    if I[I_FILTER_ON] == 0:
        return _ls_update(R, F, I, eps, W, n, np_, False)
    if I[I_SWAPPED] == 0:
        OUT = _filter_step(F, I, R, EPS, W, wp, n, np_, False)
        return _ls_update(R, F, I, OUT[:, 0], OUT[:, 1:], n, np_, True)
    for i in range(n):
        s = 0.0
        for j in range(np_):
            s += W[i, j] * p[j]
        wp[i] = s
    OUT = _filter_step(F, I, R, EPS, W, wp, n, np_, True)
    epsf = _seg(F, I, O_EPSF, n)
    for i in range(n):
        s = 0.0
        for j in range(np_):
            s += OUT[i, 1 + j] * p[j]
        epsf[i] = s + OUT[i, 0]
    return _ls_update(R, F, I, epsf, OUT[:, 1:], n, np_, True)


@njit(_SIG_POST, **_OPTS)
def post(R, F, I, FL, M, h, reg):  # noqa: ANN001, ANN201
    """After Pinocchio (M, h at the model's p; reg the joint-torque regressor of the known
    robot): τ, ε, the adaptation (unless the sample is stale), then `finish`. Returns ST_DONE,
    ST_SOLVE (Lu-Meng: solve with M̂ in Python, then `lumeng`) or −1 (singular covariance)."""
    n = I[I_N]
    np_ = I[I_NP]
    kind = I[I_KIND]
    _tau(R, M, h, n)
    if kind == KIND_ADAPTIVE or kind == KIND_LUMENG:
        _eps(R, F, I, M, n, I[I_EPS_APPLIED] != 0)
        if I[I_FRESH] == 0:  # a stale sample: τ from p̂_k, no adaptation step
            finish(R, F, I, FL)
            return ST_DONE
        W = _regressor(F, I, reg, n, np_)
        if kind == KIND_LUMENG:
            rhs = _mat(F, I, O_RHS, n, np_ + 1)
            for i in range(n):
                for j in range(np_):
                    rhs[i, j] = W[i, j]
                rhs[i, np_] = R[KCE, i]
            return ST_SOLVE
        st = _ls_step(R, F, I, W, n, np_)
        if st < 0:
            return st
    finish(R, F, I, FL)
    return ST_DONE


@njit(_SIG_LM, **_OPTS)
def lumeng(R, F, I, FL, x):  # noqa: ANN001, ANN201
    """Lu-Meng's gradient step (baselines.LuMengAdaptation) on x = M̂⁻¹ [W | K_c e], then
    `finish`."""
    n = I[I_N]
    np_ = I[I_NP]
    phi = _mat(F, I, O_PHI, n, np_)
    z = R[TMP2]
    for i in range(n):
        md = R[MD, i]
        for j in range(np_):
            phi[i, j] = md * x[i, j]
        z[i] = (R[SV, i] + x[i, np_]) * md
    p = _seg(F, I, O_PHAT, np_)
    zz = z
    if I[I_FILTER_ON] != 0:
        wp = R[TMP]
        if I[I_SWAPPED] != 0:
            for i in range(n):
                s = 0.0
                for j in range(np_):
                    s += phi[i, j] * p[j]
                wp[i] = s
            OUT = _filter_step(F, I, R, TMP2, phi, wp, n, np_, True)
            zf = _seg(F, I, O_EPSF, n)
            for i in range(n):
                s = 0.0
                for j in range(np_):
                    s += OUT[i, 1 + j] * p[j]
                zf[i] = s + OUT[i, 0]
            zz = zf
        else:
            OUT = _filter_step(F, I, R, TMP2, phi, wp, n, np_, False)
            zz = OUT[:, 0]
        phi_f = OUT[:, 1:]
    else:
        phi_f = phi
    gdt = _seg(F, I, O_GDT, np_)
    div = False
    amax = 0.0
    for j in range(np_):
        s = 0.0
        for i in range(n):
            s += phi_f[i, j] * zz[i]
        p[j] -= s * gdt[j]
        if not math.isfinite(p[j]):
            div = True
        amax = max(amax, abs(p[j]))
    if amax > F[I[O_SC] + S_PBOUND]:
        div = True
    I[I_DIVERGED] = 1 if div else 0
    finish(R, F, I, FL)
    return ST_DONE
