"""The mock's position estimate: the truth plus a seeded, slowly varying error.

PX4's EKF2 on SIH reports a position that is not the simulator's truth: in the recorded
flights (tests/data/px4_traces/) the horizontal estimate wandered 0.2-0.7 m from the SIH
ground truth with periods of several seconds, and the altitude estimate sat 0.3-1.1 m above
the truth for tens of seconds. PX4 *controls the estimate*, so the vehicle's true position
follows the setpoint minus that error: the truth is where clearance is measured.

Model, per axis (north, east: the horizontal parameters; down: the vertical ones):

* a bias velocity ``b_v``: a first-order Gauss-Markov process (time constant
  ``velocity_tau_s``, stationary standard deviation ``velocity_sigma_m_s``);
* a wander ``w`` that integrates ``b_v`` and is pulled back to zero with time constant
  ``position_tau_s``, so it is smooth and bounded (a second-order Gauss-Markov process);
* an offset ``o``: ``offset_mean_m`` plus a first-order Gauss-Markov process of
  ``offset_sigma_m`` that changes over minutes (``offset_tau_s``), the part of the error
  that stays for a whole flight (PX4's altitude estimate sat 0.06-0.65 m above the truth
  at each of seven armings: a mean of -0.3 m down);
* the bias ``b = w + o``; what goes on the wire: position ``truth + b + n`` (white noise
  ``n`` of ``noise_m``), velocity ``truth + dw/dt`` (``b_v - w / position_tau_s``: the
  reported velocity stays the derivative of the reported position, as an EKF's does).

The mock's controller acts on the estimate: the position setpoints handed to the vehicle
model are shifted by ``-b`` and the velocity setpoints by ``-dw/dt``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AxisErrorModel:
    """Error model of one group of axes (horizontal or vertical).

    Parameters
    ----------
    velocity_sigma_m_s
        Stationary standard deviation of the bias velocity [m/s].
    velocity_tau_s
        Time constant of the bias velocity [s].
    position_tau_s
        Time constant of the bias's pull back to zero [s].
    offset_sigma_m
        Stationary standard deviation of the slow offset about its mean [m].
    offset_tau_s
        Time constant of the slow offset [s].
    noise_m
        Standard deviation of the white noise on each reported position [m].
    offset_mean_m
        Mean of the slow offset [m] (NED: negative down is an estimate above the truth).
    """

    velocity_sigma_m_s: float
    velocity_tau_s: float
    position_tau_s: float
    offset_sigma_m: float
    offset_tau_s: float
    noise_m: float
    offset_mean_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("velocity_sigma_m_s", "offset_sigma_m", "noise_m"):
            value = getattr(self, name)
            if not (value >= 0.0 and math.isfinite(value)):
                raise ValueError(f"AxisErrorModel.{name} must be >= 0, got {value}")
        for name in ("velocity_tau_s", "position_tau_s", "offset_tau_s"):
            value = getattr(self, name)
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"AxisErrorModel.{name} must be positive, got {value}")

    @property
    def wander_sigma_m(self) -> float:
        """Stationary standard deviation of the wander [m] (the second-order process)."""
        tv, tp = self.velocity_tau_s, self.position_tau_s
        return self.velocity_sigma_m_s * math.sqrt(tv * tp * tp / (tv + tp))

    @property
    def bias_sigma_m(self) -> float:
        """Stationary standard deviation of the bias, wander and offset [m]."""
        return math.hypot(self.wander_sigma_m, self.offset_sigma_m)


@dataclass(frozen=True)
class EstimatorErrorModel:
    """Horizontal and vertical estimate error of the mock (see the module docstring).

    The defaults are fitted to four PX4 SITL (SIH, EKF2, 02e73e3b6f) flights recorded for
    tests/data/px4_traces/ (estimate minus SIH truth in the air, per horizontal axis: std
    0.05-0.18 m within a flight around a per-flight mean of up to 0.38 m, 1/e time 2-5 s;
    in HOLD the velocity error's std 0.09-0.28 m/s, 1/e time 1.3-5 s; vertical: std
    0.06-0.35 m, from 1.13 m above to 0.94 m below the truth, 1/e time 1-7 s).
    ``tests/mock/test_mock_modes_px4.py`` compares the statistics.
    """

    horizontal: AxisErrorModel = AxisErrorModel(
        velocity_sigma_m_s=0.24,
        velocity_tau_s=1.5,
        position_tau_s=1.0,
        offset_sigma_m=0.17,
        offset_tau_s=120.0,
        noise_m=0.02,
    )
    vertical: AxisErrorModel = AxisErrorModel(
        velocity_sigma_m_s=0.15,
        velocity_tau_s=1.5,
        position_tau_s=4.0,
        offset_sigma_m=0.2,
        offset_tau_s=120.0,
        noise_m=0.03,
        offset_mean_m=-0.3,
    )


class EstimatorError:
    """The evolving error of the estimate, stepped with time passed in.

    Parameters
    ----------
    model
        Error model.
    seed
        Seed of its random draws (``np.random.default_rng``).
    """

    def __init__(self, model: EstimatorErrorModel, seed: int) -> None:
        self.model = model
        self._rng = np.random.default_rng(seed)
        axes = (model.horizontal, model.horizontal, model.vertical)
        self._axes = axes
        # Start from the stationary distribution, so the first seconds look like the rest.
        self._wander_m = [float(self._rng.normal(0.0, a.wander_sigma_m)) for a in axes]
        self._offset_m = [float(self._rng.normal(0.0, a.offset_sigma_m)) for a in axes]
        self._mean_m = [a.offset_mean_m for a in axes]
        self.bias_m = [
            w + o + m for w, o, m in zip(self._wander_m, self._offset_m, self._mean_m, strict=True)
        ]
        self._bv = [float(self._rng.normal(0.0, a.velocity_sigma_m_s)) for a in axes]
        self.bias_m_s = [
            bv - w / a.position_tau_s
            for bv, w, a in zip(self._bv, self._wander_m, axes, strict=True)
        ]
        self._buffer = self._rng.standard_normal(4096 * 3)
        self._next = 0

    def _gauss(self) -> float:
        if self._next >= len(self._buffer):
            self._buffer = self._rng.standard_normal(len(self._buffer))
            self._next = 0
        value = float(self._buffer[self._next])
        self._next += 1
        return value

    def step(self, dt_s: float) -> None:
        """Advance the bias by ``dt_s`` [s]."""
        if dt_s <= 0.0:
            return
        for i, axis in enumerate(self._axes):
            decay = math.exp(-dt_s / axis.velocity_tau_s)
            spread = axis.velocity_sigma_m_s * math.sqrt(1.0 - decay * decay)
            self._bv[i] = self._bv[i] * decay + spread * self._gauss()
            w = self._wander_m[i]
            rate = self._bv[i] - w / axis.position_tau_s
            w += rate * dt_s
            self._wander_m[i] = w
            self.bias_m_s[i] = rate
            decay = math.exp(-dt_s / axis.offset_tau_s)
            spread = axis.offset_sigma_m * math.sqrt(1.0 - decay * decay)
            self._offset_m[i] = self._offset_m[i] * decay + spread * self._gauss()
            self.bias_m[i] = w + self._offset_m[i] + self._mean_m[i]

    def noise_m(self) -> tuple[float, float, float]:
        """A fresh draw of the white position noise [m]."""
        h, v = self.model.horizontal.noise_m, self.model.vertical.noise_m
        return (h * self._gauss(), h * self._gauss(), v * self._gauss())
