"""A planar range scan, as the planner consumes it (see docs/frames.md).

Beam ``k`` points at body-frame bearing ``angle_min_rad + k * angle_increment_rad``, measured
from the vehicle's forward axis towards its right (clockwise seen from above, as yaw is in
NED). The world bearing of a beam is therefore ``yaw_rad + angle`` from north towards east.
A range that is ``inf`` or ``>= range_max_m`` is a max-range return (free space up to
``range_max_m``, no obstacle); ``NaN`` or a range below ``range_min_m`` is invalid and ignored.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Scan:
    """One 2D range scan.

    Parameters
    ----------
    timestamp_s
        Time of the scan on the sender's clock [s].
    angle_min_rad, angle_increment_rad
        Body-frame bearing of the first beam and the step between beams [rad].
    range_min_m, range_max_m
        Valid range interval of the sensor [m].
    ranges_m
        Measured ranges [m], float32 or float64, one per beam.
    mount_forward_m, mount_right_m
        Sensor position in the body frame (forward, right) [m].
    """

    timestamp_s: float
    angle_min_rad: float
    angle_increment_rad: float
    range_min_m: float
    range_max_m: float
    ranges_m: NDArray[np.floating]
    mount_forward_m: float = 0.0
    mount_right_m: float = 0.0
    frame_id: str = field(default="body_frd")

    @property
    def n_beams(self) -> int:
        return int(self.ranges_m.shape[0])

    def body_angles_rad(self) -> NDArray[np.float64]:
        """Body-frame bearing of every beam [rad]."""
        return self.angle_min_rad + self.angle_increment_rad * np.arange(
            self.n_beams, dtype=np.float64
        )
