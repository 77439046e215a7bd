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
    channel by one period with u held; x and xd are the states at the current sample.
    """

    def __init__(self, c: FloatArray, k: FloatArray, g: FloatArray, dt: float, shape: tuple[int, ...]):
        c_b, k_b, g_b = (np.broadcast_to(np.asarray(v, dtype=np.float64), shape) for v in (c, k, g))
        self._p11, self._p12, self._p21, self._p22 = (np.empty(shape) for _ in range(4))
        self._g1, self._g2 = np.empty(shape), np.empty(shape)
        # Identical (c, k, g) channels share one matrix; compute each distinct triple once.
        cache: dict[tuple[float, float, float], tuple[FloatArray, FloatArray]] = {}
        for idx in np.ndindex(*shape):
            key = (float(c_b[idx]), float(k_b[idx]), float(g_b[idx]))
            if key not in cache:
                cache[key] = zoh_second_order(key[0], key[1], key[2], dt)
            phi, gam = cache[key]
            self._p11[idx], self._p12[idx] = phi[0, 0], phi[0, 1]
            self._p21[idx], self._p22[idx] = phi[1, 0], phi[1, 1]
            self._g1[idx], self._g2[idx] = gam
        self.x = np.zeros(shape)
        self.xd = np.zeros(shape)
        self._t1 = np.empty(shape)
        self._t2 = np.empty(shape)

    def reset(self) -> None:
        self.x.fill(0.0)
        self.xd.fill(0.0)

    def advance(self, u: FloatArray) -> None:
        t1, t2 = self._t1, self._t2
        np.multiply(self._p11, self.x, out=t1)
        np.multiply(self._p12, self.xd, out=t2)
        t1 += t2
        np.multiply(self._g1, u, out=t2)
        t1 += t2  # t1 = new x
        np.multiply(self._p21, self.x, out=self.x)
        np.multiply(self._p22, self.xd, out=t2)
        self.x += t2
        np.multiply(self._g2, u, out=t2)
        self.x += t2  # self.x now holds the new xd
        self.xd, self.x = self.x, self.xd  # swap buffers without allocation
        self.x[...] = t1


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
        self._y = np.zeros((n, n_p + 1))
        self.eps_f = self._y[:, 0]
        self.W_f = self._y[:, 1:]

    def reset(self) -> None:
        self._bank.reset()
        self._y.fill(0.0)

    def discrete_poles(self) -> FloatArray:
        """Eigenvalues of the per-channel transition matrix (= exp(roots(Λ)·dt) for exact ZOH)."""
        b = self._bank
        phi = np.array([[b._p11[0, 0], b._p12[0, 0]], [b._p21[0, 0], b._p22[0, 0]]])
        return np.linalg.eigvals(phi)

    def step(self, eps: FloatArray, W: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Filtered (ε_f, W_f) at this sample, views into the filter (valid until the next step)."""
        self._y[...] = self._bank.x
        self._u[:, 0] = eps
        self._u[:, 1:] = W
        self._bank.advance(self._u)
        return self.eps_f, self.W_f
