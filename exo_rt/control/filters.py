"""Exact (zero-order-hold) discretisation of second-order linear filters, and the regressor
filter a / Λ(D) of eqs. 34, 35 applied to ε and every column of W.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

FloatArray = np.ndarray


def expm_small(a: FloatArray) -> FloatArray:
    """Matrix exponential of a small dense matrix (scaling and squaring, Taylor to degree 20).

    Only used at construction; a few 3x3 matrices, so accuracy matters more than speed.
    """
    a = np.asarray(a, dtype=np.float64)
    norm = float(np.max(np.sum(np.abs(a), axis=1))) if a.size else 0.0
    squarings = max(0, int(math.ceil(math.log2(norm / 0.25)))) if norm > 0.25 else 0
    x = a / (2.0**squarings)
    result = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for k in range(1, 21):
        term = term @ x / k
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


def zoh_second_order(c: float, k: float, gain: float, dt: float) -> tuple[FloatArray, FloatArray]:
    """ZOH transition (Φ 2x2, Γ 2) of  ẍ + c ẋ + k x = gain·u  with state (x, ẋ), u held over dt.

    Exact for piecewise-constant u: x_{k+1} = Φ x_k + Γ u_k with Φ = e^{A dt}, Γ = ∫_0^dt e^{A s} b ds,
    both read off the exponential of the augmented matrix [[A, b], [0, 0]] · dt.
    """
    aug = np.zeros((3, 3))
    aug[0, 1] = 1.0
    aug[1, 0] = -k
    aug[1, 1] = -c
    aug[1, 2] = gain
    e = expm_small(aug * dt)
    return e[:2, :2].copy(), e[:2, 2].copy()


class SecondOrderBank:
    """Independent channels ẍ + c ẋ + k x = g u, discretised exactly (ZOH), any array shape.

    c, k, g broadcast against the channel shape (e.g. per joint rows). `advance(u)` moves every
    channel by one period with u held; x and xd are the states at the current sample (views
    into the current state buffer: re-read them after `advance`, writing into them is fine).
    extra_rows: scratch rows stored after [x; ẋ] in each state buffer (`block`, `rows`).
    """

    def __init__(self, c: FloatArray, k: FloatArray, g: FloatArray, dt: float, shape: tuple[int, ...],
                 extra_rows: int = 0):
        c_b, k_b, g_b = (np.broadcast_to(np.asarray(v, dtype=np.float64), shape) for v in (c, k, g))
        # Rows [x⁺ ; ẋ⁺] of the transition, stacked so that one broadcast multiply produces both
        # rows: x⁺ = (Φ11 x + Φ12 ẋ) + Γ1 u, ẋ⁺ = (Φ21 x + Φ22 ẋ) + Γ2 u, the same operation
        # order (hence the same rounding) as the two rows written out.
        two = (2,) + tuple(shape)
        self._phi_x, self._phi_xd, self._gam = np.empty(two), np.empty(two), np.empty(two)
        # Identical (c, k, g) channels share one matrix; compute each distinct triple once.
        cache: dict[tuple[float, float, float], tuple[FloatArray, FloatArray]] = {}
        for idx in np.ndindex(*shape):
            key = (float(c_b[idx]), float(k_b[idx]), float(g_b[idx]))
            if key not in cache:
                cache[key] = zoh_second_order(key[0], key[1], key[2], dt)
            phi, gam = cache[key]
            self._phi_x[(0,) + idx], self._phi_xd[(0,) + idx] = phi[0, 0], phi[0, 1]
            self._phi_x[(1,) + idx], self._phi_xd[(1,) + idx] = phi[1, 0], phi[1, 1]
            self._gam[(0,) + idx], self._gam[(1,) + idx] = gam
        # Two state buffers [x ; ẋ (; extra rows)]: advance writes the next state into the idle
        # one, then swaps. extra_rows: scratch rows that travel with the state (the impedance
        # generator keeps ẍ there so [x; ẋ; ẍ] is one block); advance never writes them.
        full = (2 + int(extra_rows),) + tuple(shape)
        self._states = (np.zeros(full), np.zeros(full))
        self._pairs = tuple(st[:2] for st in self._states)
        self._rows = tuple(tuple(st) for st in self._states)
        self._views = tuple((r[0], r[1]) for r in self._rows)
        self._cur = 0
        self.x, self.xd = self._views[0]
        self._tmp = np.empty(two)

    @property
    def state(self) -> FloatArray:
        """[x ; ẋ] (2, *shape) at the current sample (a view, replaced by `advance`)."""
        return self._pairs[self._cur]

    @property
    def block(self) -> FloatArray:
        """[x ; ẋ ; extra rows] (2 + extra_rows, *shape) at the current sample."""
        return self._states[self._cur]

    @property
    def rows(self) -> tuple[FloatArray, ...]:
        """(x, ẋ, *extra rows) of the current sample, as views."""
        return self._rows[self._cur]

    def reset(self) -> None:
        for st in self._states:  # both: views of the idle one may still be read (RegressorFilter)
            st.fill(0.0)

    def advance_periods(self, u: FloatArray, periods: int) -> None:
        """`periods` advances with u held: the exact (ZOH) transition over periods·dt, as the
        product of one-period transitions (so periods = 1 is `advance` itself)."""
        for _ in range(periods):
            self.advance(u)

    def advance(self, u: FloatArray) -> None:
        nxt = 1 - self._cur
        new, tmp = self._pairs[nxt], self._tmp
        np.multiply(self._phi_x, self.x, out=new)
        np.multiply(self._phi_xd, self.xd, out=tmp)
        new += tmp
        np.multiply(self._gam, u, out=tmp)
        new += tmp
        self._cur = nxt
        self.x, self.xd = self._views[nxt]


@dataclass(frozen=True)
class FilterParams:
    """a / Λ(D), Λ(D) = D² + λ1 D + λ2 (eqs. 34, 35); paper values a = 5, λ1 = 7, λ2 = 12."""

    a: float = 5.0
    lambda1: float = 7.0
    lambda2: float = 12.0

    def __post_init__(self) -> None:
        for name in ("a", "lambda1", "lambda2"):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise ValueError(f"FilterParams.{name}: must be a finite number > 0, got {val!r}")

    @property
    def dc_gain(self) -> float:
        return self.a / self.lambda2

    def continuous_poles(self) -> FloatArray:
        return np.roots([1.0, self.lambda1, self.lambda2])


class RegressorFilter:
    """The same a/Λ(D) on ε (n) and on every column of W (n x n_p) (eq. 34), ZOH-exact at dt.

    The output at sample k is the filter state at t_k (strictly proper: the input of sample k
    first shows at k+1). ε and W see the identical delay, so ε_f = W_f p̃ holds whenever p̃ is
    constant, which is what eq. 34 relies on.
    """

    def __init__(self, params: FilterParams, dt: float, n: int, n_p: int):
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"RegressorFilter: dt must be finite and > 0, got {dt!r}")
        self.params = params
        self.dt = dt
        self.n, self.n_p = n, n_p
        self._bank = SecondOrderBank(params.lambda1, params.lambda2, params.a, dt, (n, n_p + 1))
        self._u = np.zeros((n, n_p + 1))
        self._u_eps = self._u[:, 0]
        self._u_W = self._u[:, 1:]
        # The output is the state before the advance; the bank writes the next state into its
        # other buffer, so views of the current one stay valid until the next step (no copy).
        self._outs = tuple((x[:, 0], x[:, 1:]) for x, _ in self._bank._views)
        self.eps_f, self.W_f = self._outs[self._bank._cur]
        # [ε_f | W_f] of the last step as one flat contiguous view (a single finiteness sum).
        self._flat_outs = tuple(x.reshape(-1) for x, _ in self._bank._views)
        self.out_flat = self._flat_outs[self._bank._cur]

    def reset(self) -> None:
        self._bank.reset()
        self.eps_f, self.W_f = self._outs[self._bank._cur]
        self.out_flat = self._flat_outs[self._bank._cur]

    def discrete_poles(self) -> FloatArray:
        """Eigenvalues of the per-channel transition matrix (= exp(roots(Λ)·dt) for exact ZOH)."""
        b = self._bank
        phi = np.array([[b._phi_x[0, 0, 0], b._phi_xd[0, 0, 0]],
                        [b._phi_x[1, 0, 0], b._phi_xd[1, 0, 0]]])
        return np.linalg.eigvals(phi)

    def step(self, eps: FloatArray, W: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Filtered (ε_f, W_f) at this sample, views into the filter (valid until the next step)."""
        bank = self._bank
        self.eps_f, self.W_f = out = self._outs[bank._cur]
        self.out_flat = self._flat_outs[bank._cur]
        self._u_eps[...] = eps
        self._u_W[...] = W
        bank.advance(self._u)
        return out

    def step_difference(self, eps: FloatArray, wp: FloatArray,
                        W: FloatArray) -> tuple[FloatArray, FloatArray]:
        """`step(eps − wp, W)` with the difference written straight into the input stage."""
        bank = self._bank
        self.eps_f, self.W_f = out = self._outs[bank._cur]
        self.out_flat = self._flat_outs[bank._cur]
        np.subtract(eps, wp, out=self._u_eps)
        self._u_W[...] = W
        bank.advance(self._u)
        return out
