"""PoseHistory: the pose at a scan's time."""

from __future__ import annotations

import math

import pytest

from coaa_offboard.core.posehistory import PoseHistory


def test_interpolates_between_samples_and_clamps_outside() -> None:
    h = PoseHistory()
    assert h.at(1.0) is None
    h.add(0.0, 0.0, 0.0, 0.0)
    h.add(0.1, 0.5, -0.2, 0.2)
    h.add(0.2, 1.0, -0.4, 0.4)
    assert h.at(0.15) == pytest.approx((0.75, -0.3, 0.3))
    assert h.at(-1.0) == (0.0, 0.0, 0.0)
    assert h.at(9.0) == (1.0, -0.4, 0.4)


def test_yaw_interpolates_across_pi() -> None:
    h = PoseHistory()
    h.add(0.0, 0.0, 0.0, math.pi - 0.1)
    h.add(1.0, 0.0, 0.0, -math.pi + 0.1)
    _, _, yaw = h.at(0.5)  # type: ignore[misc]
    assert abs(math.remainder(yaw - math.pi, 2 * math.pi)) < 1e-9


def test_keeps_only_recent_and_in_order() -> None:
    h = PoseHistory(3)
    for k in range(5):
        h.add(float(k), float(k), 0.0, 0.0)
    h.add(2.5, 99.0, 0.0, 0.0)  # out of order: ignored
    assert len(h) == 3
    assert h.at(0.0) == (2.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        PoseHistory(0)
