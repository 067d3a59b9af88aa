"""Dynamics constraining of COAA*: the first-order velocity filter of Eq. 12.

The paper writes the filter in the Laplace domain, V_out / V_target = 1 / (1 + K s). At a
loop period dt its exact zero-order-hold discretisation is

    v[n+1] = v[n] + alpha (v_target[n] - v[n]),   alpha = 1 - exp(-dt / K),

which matches the continuous step response 1 - exp(-t / K) at every sample. The paper leaves
room for other smoothers ("a simple case of pick and place"), so filters share the
:class:`VelocityFilter` protocol; :class:`AccelLimitedFilter` adds an optional limit on the
change of the command per tick.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

Vec = NDArray[np.float64]


class VelocityFilter(Protocol):
    """Turns the target velocity into the velocity command, one tick at a time."""

    def reset(self, velocity_ne_m_s: Vec) -> None:
        """Set the filter state (e.g. to the vehicle's velocity at take-over)."""

    def step(self, target_ne_m_s: Vec, dt_s: float) -> Vec:
        """Advance one tick of ``dt_s`` [s]; return the command [m/s]."""

    @property
    def output(self) -> Vec:
        """The last command [m/s]."""


class FirstOrderFilter:
    """Eq. 12 discretised exactly at the loop period; tau_s = K [s] (0 = pass-through)."""

    def __init__(self, tau_s: float, dimension: int = 2) -> None:
        if tau_s < 0.0:
            raise ValueError(f"tau_s must be >= 0, got {tau_s}")
        self.tau_s = tau_s
        self._v = np.zeros(dimension)

    def reset(self, velocity_ne_m_s: Vec) -> None:
        self._v = np.array(velocity_ne_m_s, dtype=np.float64)

    def step(self, target_ne_m_s: Vec, dt_s: float) -> Vec:
        alpha = 1.0 if self.tau_s == 0.0 else 1.0 - float(np.exp(-dt_s / self.tau_s))
        self._v = self._v + alpha * (np.asarray(target_ne_m_s, dtype=np.float64) - self._v)
        return self._v.copy()

    @property
    def output(self) -> Vec:
        return self._v.copy()


class AccelLimitedFilter:
    """Wraps a filter and limits the change of its output to ``accel_m_s2 * dt`` per tick."""

    def __init__(self, inner: VelocityFilter, accel_m_s2: float) -> None:
        if not accel_m_s2 > 0.0:
            raise ValueError(f"accel_m_s2 must be > 0, got {accel_m_s2}")
        self.inner = inner
        self.accel_m_s2 = accel_m_s2
        self._v = inner.output

    def reset(self, velocity_ne_m_s: Vec) -> None:
        self.inner.reset(velocity_ne_m_s)
        self._v = np.array(velocity_ne_m_s, dtype=np.float64)

    def step(self, target_ne_m_s: Vec, dt_s: float) -> Vec:
        wanted = self.inner.step(target_ne_m_s, dt_s)
        delta = wanted - self._v
        max_delta = self.accel_m_s2 * dt_s
        norm = float(np.linalg.norm(delta))
        if norm > max_delta:
            delta *= max_delta / norm
        self._v = self._v + delta
        self.inner.reset(self._v)
        return self._v.copy()

    @property
    def output(self) -> Vec:
        return self._v.copy()


def make_filter(tau_s: float, accel_limit_m_s2: float | None) -> VelocityFilter:
    """The filter a planner uses: Eq. 12, optionally acceleration-limited."""
    base = FirstOrderFilter(tau_s)
    if accel_limit_m_s2 is None:
        return base
    return AccelLimitedFilter(base, accel_limit_m_s2)
