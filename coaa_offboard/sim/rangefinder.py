"""Simulated planar rangefinder: exact ray casting against a ground-truth :class:`World`.

Each beam is traced through the occupancy grid cell by cell with the voxel traversal of
Amanatides & Woo, "A Fast Voxel Traversal Algorithm for Ray Tracing" (Eurographics 1987),
compiled with numba. The returned range is the exact distance to the boundary of the first
blocked cell the beam enters, so the only geometric error is the world's rasterisation.

Conventions (``coaa_offboard/core/scan.py``): beam ``k`` has body-frame angle
``angle_min + k * increment`` from the forward axis towards the right; its world bearing is
``yaw + angle`` from north towards east. No obstacle within ``range_max_m`` gives ``inf``; a
dropout gives ``NaN``; a sensor that starts inside an obstacle reads ``0`` (below
``range_min_m``, hence invalid). Outside the world grid is free space.

This is the model the live simulated rangefinder publishes, so keep it free of I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from coaa_offboard.core.scan import Scan
from coaa_offboard.errors import ConfigError
from coaa_offboard.sim.world import World


@dataclass(frozen=True)
class RangefinderParams:
    """Sensor model.

    Parameters
    ----------
    n_beams
        Beams per scan.
    fov_deg
        Field of view, centred on the forward axis [deg]. At 360 the beams are spaced
        ``360 / n_beams`` apart starting straight behind (-180 deg); below 360 the first and
        last beams lie on the edges of the field of view.
    range_min_m, range_max_m
        Valid range interval [m]; ``range_max_m`` is the paper's R_OBS (Table 1: 10 m).
    noise_std_m
        Standard deviation of the Gaussian noise added to every return [m].
    dropout_prob
        Probability that a beam returns nothing (NaN).
    rate_hz
        Scan rate of the live publisher [Hz] (not used by :func:`simulate_scan`).
    mount_forward_m, mount_right_m
        Sensor position in the body frame [m].
    """

    n_beams: int = 360
    fov_deg: float = 360.0
    range_max_m: float = 10.0
    range_min_m: float = 0.1
    noise_std_m: float = 0.0
    dropout_prob: float = 0.0
    rate_hz: float = 10.0
    mount_forward_m: float = 0.0
    mount_right_m: float = 0.0

    def __post_init__(self) -> None:
        checks = (
            ("n_beams", self.n_beams >= 1, ">= 1"),
            ("fov_deg", 0.0 < self.fov_deg <= 360.0, "in (0, 360]"),
            ("range_max_m", 0.0 < self.range_max_m < math.inf, "positive and finite"),
            ("range_min_m", 0.0 <= self.range_min_m < self.range_max_m, "in [0, range_max_m)"),
            ("noise_std_m", 0.0 <= self.noise_std_m < math.inf, ">= 0 and finite"),
            ("dropout_prob", 0.0 <= self.dropout_prob <= 1.0, "in [0, 1]"),
            ("rate_hz", 0.0 < self.rate_hz < math.inf, "positive and finite"),
            ("mount_forward_m", math.isfinite(self.mount_forward_m), "finite"),
            ("mount_right_m", math.isfinite(self.mount_right_m), "finite"),
        )
        for name, ok, expected in checks:
            if not ok:
                raise ConfigError(
                    f"rangefinder.{name} must be {expected}, got {getattr(self, name)!r}"
                )

    @property
    def angle_min_rad(self) -> float:
        return -0.5 * math.radians(self.fov_deg)

    @property
    def angle_increment_rad(self) -> float:
        fov = math.radians(self.fov_deg)
        if self.fov_deg >= 360.0:
            return fov / self.n_beams
        return fov / (self.n_beams - 1) if self.n_beams > 1 else 0.0

    def body_angles_rad(self) -> NDArray[np.float64]:
        """Body-frame angle of every beam [rad]."""
        k = np.arange(self.n_beams, dtype=np.float64)
        return self.angle_min_rad + self.angle_increment_rad * k


def _cast_rays_py(
    blocked: NDArray[np.bool_],
    u0: float,
    v0: float,
    cos_b: NDArray[np.float64],
    sin_b: NDArray[np.float64],
    max_t: float,
    out: NDArray[np.float64],
) -> None:
    """Distance [cells] along each beam to the first blocked cell, or inf beyond ``max_t``.

    ``(u0, v0)`` is the start in continuous cell coordinates (north, east); beam ``k`` has
    direction ``(cos_b[k], sin_b[k])`` in the same axes.
    """
    n_rows, n_cols = blocked.shape
    i0 = math.floor(u0)
    j0 = math.floor(v0)
    inside0 = 0 <= i0 < n_rows and 0 <= j0 < n_cols
    if inside0 and blocked[i0, j0]:
        out[:] = 0.0
        return
    for k in range(cos_b.shape[0]):
        du = cos_b[k]
        dv = sin_b[k]
        i = i0
        j = j0
        if du > 0.0:
            step_i = 1
            t_max_u = (i0 + 1 - u0) / du
            t_delta_u = 1.0 / du
        elif du < 0.0:
            step_i = -1
            t_max_u = (u0 - i0) / -du
            t_delta_u = -1.0 / du
        else:
            step_i = 0
            t_max_u = math.inf
            t_delta_u = math.inf
        if dv > 0.0:
            step_j = 1
            t_max_v = (j0 + 1 - v0) / dv
            t_delta_v = 1.0 / dv
        elif dv < 0.0:
            step_j = -1
            t_max_v = (v0 - j0) / -dv
            t_delta_v = -1.0 / dv
        else:
            step_j = 0
            t_max_v = math.inf
            t_delta_v = math.inf
        hit = math.inf
        while True:
            if t_max_u < t_max_v:
                i += step_i
                t = t_max_u
                t_max_u += t_delta_u
            else:
                j += step_j
                t = t_max_v
                t_max_v += t_delta_v
            if t > max_t:
                break
            if 0 <= i < n_rows and 0 <= j < n_cols:
                if blocked[i, j]:
                    hit = t
                    break
            elif (
                (i < 0 and step_i <= 0)
                or (i >= n_rows and step_i >= 0)
                or (j < 0 and step_j <= 0)
                or (j >= n_cols and step_j >= 0)
            ):
                break  # left the grid for good
        out[k] = hit


_cast_rays: Any = numba.njit(cache=True, nogil=True)(_cast_rays_py)


def cast_rays(
    world: World,
    north_m: float,
    east_m: float,
    bearings_rad: NDArray[np.float64],
    range_max_m: float,
) -> NDArray[np.float64]:
    """Exact range [m] from a NED point along world bearings to the first obstacle.

    ``inf`` where nothing is hit within ``range_max_m``; ``0`` for every beam if the point is
    inside an obstacle.
    """
    spec = world.spec
    res = spec.resolution_m
    bearings = np.ascontiguousarray(bearings_rad, dtype=np.float64)
    out = np.empty(bearings.shape[0], dtype=np.float64)
    _cast_rays(
        world.blocked,
        (north_m - spec.origin_n_m) / res,
        (east_m - spec.origin_e_m) / res,
        np.cos(bearings),
        np.sin(bearings),
        range_max_m / res,
        out,
    )
    out *= res
    return out


def simulate_scan(
    world: World,
    north_m: float,
    east_m: float,
    yaw_rad: float,
    params: RangefinderParams,
    timestamp_s: float,
    rng: np.random.Generator | None = None,
) -> Scan:
    """One scan of the sensor on a vehicle at NED ``(north_m, east_m)`` with heading ``yaw_rad``.

    Parameters
    ----------
    world
        Ground truth.
    north_m, east_m
        Vehicle position [m]; the sensor sits at the body-frame mount offset from it.
    yaw_rad
        Heading, from north towards east [rad].
    params
        Sensor model.
    timestamp_s
        Copied into the scan [s].
    rng
        Source of noise and dropouts; required when either is enabled. Every call draws
        ``n_beams`` normals and ``n_beams`` uniforms, so a seeded generator reproduces a run.

    Returns
    -------
    Scan
        Ranges as float64; ``inf`` for no return within range, ``NaN`` for dropouts.
    """
    noisy = params.noise_std_m > 0.0 or params.dropout_prob > 0.0
    if noisy and rng is None:
        raise ValueError("simulate_scan needs an rng when noise_std_m or dropout_prob is set")
    cos_y, sin_y = math.cos(yaw_rad), math.sin(yaw_rad)
    sensor_n = north_m + params.mount_forward_m * cos_y - params.mount_right_m * sin_y
    sensor_e = east_m + params.mount_forward_m * sin_y + params.mount_right_m * cos_y
    angles = params.body_angles_rad()
    ranges = cast_rays(world, sensor_n, sensor_e, yaw_rad + angles, params.range_max_m)
    if noisy and rng is not None:
        noise = rng.standard_normal(params.n_beams) * params.noise_std_m
        drop = rng.random(params.n_beams) < params.dropout_prob
        hit = np.isfinite(ranges)
        ranges[hit] = np.maximum(ranges[hit] + noise[hit], 0.0)
        ranges[ranges > params.range_max_m] = np.inf
        ranges[drop] = np.nan
    return Scan(
        timestamp_s=timestamp_s,
        angle_min_rad=params.angle_min_rad,
        angle_increment_rad=params.angle_increment_rad,
        range_min_m=params.range_min_m,
        range_max_m=params.range_max_m,
        ranges_m=ranges,
        mount_forward_m=params.mount_forward_m,
        mount_right_m=params.mount_right_m,
    )
