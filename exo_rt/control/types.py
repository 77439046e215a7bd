"""Value types shared by every controller: inputs, outputs, impedance parameters.

Inputs and outputs are plain mutable containers of preallocated arrays so that the 1 kHz loop can
refill them in place; a law owns its `ControlOutput` and overwrites it every `step`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Mapping

import numpy as np

FloatArray = np.ndarray

# np.dot without its Python-level __array_function__ dispatcher: the same C function, for the
# per-cycle code that calls it some 16 times a cycle.
fast_dot = getattr(np.dot, "_implementation", np.dot)


def as_vector(value: float | FloatArray, n: int, name: str, where: str) -> FloatArray:
    """A finite float64 vector of length n from a scalar or a length-n sequence (else ValueError)."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    elif arr.shape != (n,):
        raise ValueError(f"{where}: {name} must be a scalar or have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{where}: {name} must be finite, got {arr.tolist()}")
    return arr.copy()


@dataclass(frozen=True)
class ImpedanceParams:
    """Desired impedance M_d, C_d, K_d of eq. 5 (diagonal: scalars or per-joint vectors).

    Defaults are the paper's eq. 36: M_d = 0.1 I, C_d = 10 I, K_d = 100 I.
    """

    Md: float | tuple[float, ...] = 0.1
    Cd: float | tuple[float, ...] = 10.0
    Kd: float | tuple[float, ...] = 100.0

    def __post_init__(self) -> None:
        for name in ("Md", "Cd", "Kd"):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.ndim > 1:
                raise ValueError(f"ImpedanceParams.{name}: must be a scalar or a vector (diagonal)")
            if not np.all(np.isfinite(arr)) or np.any(arr <= 0.0):
                raise ValueError(
                    f"ImpedanceParams.{name}: every entry must be finite and > 0, got {arr.tolist()}"
                )

    def vectors(self, n: int) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(m_d, c_d, k_d) as length-n diagonals."""
        return (
            as_vector(self.Md, n, "Md", "ImpedanceParams"),
            as_vector(self.Cd, n, "Cd", "ImpedanceParams"),
            as_vector(self.Kd, n, "Kd", "ImpedanceParams"),
        )


@dataclass
class ControlInput:
    """One sample of what the law sees (joint coordinates, SI units).

    q, v, a: robot joint angles, rates, estimated accelerations (n,).
    q0, v0, a0: measured user motion in joint coordinates (n,) (NOTES.md "Signals").
    f: cuff moments the user applies to each robot link (m,).
    tau_applied: the generalized torque that acted over the last period (n,), r(q)·u with u the
      limiter's applied setpoints of the previous cycle (filled by ControlPipeline), or None when
      the caller does not know it (then the adaptive law falls back to eq. 18's ε). Not part of
      `check_input`: a law that uses it checks it itself.
    adapt_hold: True when the last command was clamped (saturated, rate-limited or pushed by a
      joint wall): the plant then did not receive what the law assumed, so an adaptive law keeps
      its estimate for this sample (filled by ControlPipeline from the limiter's flags).
    elapsed_periods: control periods since the previous sample (>= 1; late feedback: > 1). The
      impedance generator (eq. 5) integrates over that whole time (exact discretisation, the
      previous f held). Filled by ControlPipeline from its `step` argument.
    fresh: False when the sample is stale or incomplete (feedback missing for some joints): the
      law still computes τ, but no adaptation is stepped on it (p̂ held, covariance and
      adaptation filters untouched).
    """

    t: float
    q: FloatArray
    v: FloatArray
    a: FloatArray
    q0: FloatArray
    v0: FloatArray
    a0: FloatArray
    f: FloatArray
    tau_applied: FloatArray | None = None
    adapt_hold: bool = False
    elapsed_periods: int = 1
    fresh: bool = True

    @classmethod
    def zeros(cls, n: int, m: int | None = None) -> "ControlInput":
        m = n if m is None else m
        z = lambda k: np.zeros(k)  # noqa: E731
        return cls(0.0, z(n), z(n), z(n), z(n), z(n), z(n), z(m))


def check_input(inp: ControlInput, n: int, m: int, where: str) -> None:
    """Raise ValueError naming the field if a ControlInput has the wrong shape or is non-finite."""
    for name in ("q", "v", "a", "q0", "v0", "a0", "f"):
        arr = getattr(inp, name)
        want = (m,) if name == "f" else (n,)
        if not isinstance(arr, np.ndarray) or arr.shape != want:
            got = getattr(arr, "shape", type(arr).__name__)
            raise ValueError(f"{where}: ControlInput.{name} must be an array of shape {want}, got {got}")
        # A sum is finite iff every entry is (short of 1e308 overflow): one cheap reduction.
        if not math.isfinite(arr.sum()):
            raise ValueError(f"{where}: ControlInput.{name} is not finite: {arr.tolist()}")


@dataclass
class ControlOutput:
    """What a law produced for one period (arrays are owned by the law and reused every step).

    tau: desired generalized torques (n,); q_d, v_d, a_d: desired motion (eq. 5);
    e = q - q_d, e0 = q - q0; p_hat: load estimate (4,) or None; eps: the adaptation error of
    eq. 18 (n,) or None; diagnostics: small named arrays/floats specific to the law.
    """

    tau: FloatArray
    q_d: FloatArray
    v_d: FloatArray
    a_d: FloatArray
    e: FloatArray
    e0: FloatArray
    p_hat: FloatArray | None = None
    eps: FloatArray | None = None
    diagnostics: Mapping[str, FloatArray | float | int | bool] = field(default_factory=dict)

    @classmethod
    def zeros(cls, n: int, n_p: int | None = None, with_eps: bool = False) -> "ControlOutput":
        return cls(
            tau=np.zeros(n), q_d=np.zeros(n), v_d=np.zeros(n), a_d=np.zeros(n),
            e=np.zeros(n), e0=np.zeros(n),
            p_hat=None if n_p is None else np.zeros(n_p),
            eps=np.zeros(n) if with_eps else None,
            diagnostics={},
        )
