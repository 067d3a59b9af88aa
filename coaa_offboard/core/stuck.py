"""Stuck detection of COAA*: the moving-average speed window, Eqs. 14-16.

N = f * t_f samples (Eq. 14) of the vehicle's speed |V| are kept; their mean (Eq. 16, the
discrete form of Eq. 15) below a threshold raises the "Drone Is Stuck" (DIS) flag. The flag
cannot rise before the window has filled, so it rises at most t_f after the vehicle stops.
"""

from __future__ import annotations

import numpy as np


class StuckDetector:
    """Moving average of |V| over the last ``window_samples`` ticks.

    Parameters
    ----------
    window_samples
        N = f * t_f (Eq. 14).
    threshold_m_s
        DIS is raised when the mean speed is below this [m/s].
    """

    def __init__(self, window_samples: int, threshold_m_s: float) -> None:
        if window_samples < 1:
            raise ValueError(f"window_samples must be >= 1, got {window_samples}")
        self.window_samples = window_samples
        self.threshold_m_s = threshold_m_s
        self._buf = np.zeros(window_samples)
        self._count = 0
        self._sum = 0.0

    def reset(self) -> None:
        """Forget the history (after a replan, the vehicle gets a fresh window)."""
        self._buf[:] = 0.0
        self._count = 0
        self._sum = 0.0

    def update(self, speed_m_s: float) -> bool:
        """Add one speed sample [m/s]; return the DIS flag."""
        k = self._count % self.window_samples
        if self._count >= self.window_samples:
            self._sum -= self._buf[k]
        self._buf[k] = speed_m_s
        self._sum += speed_m_s
        self._count += 1
        return self.stuck

    @property
    def mean_speed_m_s(self) -> float:
        """|V|_ave of Eq. 16 over the samples so far [m/s]."""
        n = min(self._count, self.window_samples)
        return self._sum / n if n else float("nan")

    @property
    def stuck(self) -> bool:
        """The DIS flag: window full and mean speed below the threshold."""
        return self._count >= self.window_samples and self.mean_speed_m_s < self.threshold_m_s


class NetVelocityDetector:
    """|mean V| over the window: the net displacement rate (the improved trigger).

    Eq. 16 averages the speed |V|, which stays high while the vehicle circles or swings
    between two obstacles (a limit cycle). Averaging the velocity *vector* first measures
    how far the vehicle actually got in t_f, which is near zero in both cases.
    """

    def __init__(self, window_samples: int, threshold_m_s: float) -> None:
        if window_samples < 1:
            raise ValueError(f"window_samples must be >= 1, got {window_samples}")
        self.window_samples = window_samples
        self.threshold_m_s = threshold_m_s
        self._buf = np.zeros((window_samples, 2))
        self._count = 0

    def reset(self) -> None:
        self._buf[:] = 0.0
        self._count = 0

    def update(self, velocity_ne_m_s: np.ndarray) -> bool:
        self._buf[self._count % self.window_samples] = velocity_ne_m_s[:2]
        self._count += 1
        return self.stuck

    @property
    def net_speed_m_s(self) -> float:
        n = min(self._count, self.window_samples)
        if n == 0:
            return float("nan")
        mean = self._buf[:n].mean(axis=0)
        return float(np.hypot(mean[0], mean[1]))

    @property
    def stuck(self) -> bool:
        return self._count >= self.window_samples and self.net_speed_m_s < self.threshold_m_s
