"""Obstacle avoidance of COAA*: the closest-obstacle vector field, Eqs. 2-11 of the paper.

Source: "Optimized Autonomous UAV Design with Obstacle Avoidance Capability" (COAA*),
section "Obstacle Avoidance". Interpretations of the garbled equations are in
docs/algorithm.md; the short version:

* Eq. 4: u_T2P points from the UAV to the target (the formula, not the name).
* Eq. 5: theta_i is the signed angle from u_P2O_i to u_O2T_i, wrapped to (-pi, pi]. The
  paper's atan2(x, y) measures angles clockwise; with the usual atan2(y, x) the sign flips,
  so the branches of Eq. 6 are swapped accordingly: the vehicle turns perpendicular to the
  obstacle direction, *towards the side the target is on*.
* Eq. 6: |theta_i| >= pi/2 (the obstacle is not between UAV and target): head for the target.
* Eq. 7: each heading is weighted by the *other* obstacle's distance, so the closer dominates.
* Eq. 9: u_-H2T is the unit vector pointing away from the closest obstacle, -u_P2O_1.
* Eq. 10: V_a = V_max / (1 + exp(k (D_prox - D_1))), V_max/2 at D_1 = D_prox.

Vectors are (north, east) in metres, per docs/frames.md.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from coaa_offboard.core.gridspec import GridSpec
from coaa_offboard.core.params import ObstacleMode

Vec = NDArray[np.float64]
_EPS = 1e-9


@dataclass(frozen=True)
class ClosestObstacles:
    """Up to two closest obstacles within R_OBS, closest first.

    Parameters
    ----------
    points_ne_m
        Obstacle positions (north, east), shape (k, 2), k in {0, 1, 2} [m].
    distances_m
        Their distances from the vehicle, shape (k,) [m].
    """

    points_ne_m: Vec
    distances_m: Vec

    @property
    def count(self) -> int:
        return int(self.distances_m.shape[0])

    @property
    def d1_m(self) -> float:
        """Distance to the closest obstacle, inf if there is none [m]."""
        return float(self.distances_m[0]) if self.count else float("inf")


_NONE = ClosestObstacles(np.zeros((0, 2)), np.zeros(0))
_Cells = tuple[NDArray[np.bool_], NDArray[np.intp], NDArray[np.intp], Vec, Vec, Vec]
_EIGHT = np.ones((3, 3), dtype=bool)


def _window(
    occupied: NDArray[np.bool_], spec: GridSpec, position_ne_m: Vec, radius_m: float
) -> _Cells | None:
    """The occupied cells of the square window round the vehicle that holds every cell within
    ``radius_m``: (window, ii, jj, north, east, distance to the cell's edge); None if none."""
    res = spec.resolution_m
    ci, cj = spec.world_to_cell(position_ne_m[0], position_ne_m[1])
    half = int(np.ceil(radius_m / res)) + 1
    i0, i1 = max(int(ci) - half, 0), min(int(ci) + half + 1, spec.n_rows)
    j0, j1 = max(int(cj) - half, 0), min(int(cj) + half + 1, spec.n_cols)
    if i0 >= i1 or j0 >= j1:
        return None
    window = occupied[i0:i1, j0:j1]
    ii, jj = np.nonzero(window)
    if ii.size == 0:
        return None
    n = spec.origin_n_m + (ii + i0 + 0.5) * res
    e = spec.origin_e_m + (jj + j0 + 0.5) * res
    # Distance to the cell's edge rather than its centre (never below 1 mm): a cell is an
    # area, and the vehicle must keep its distance from all of it.
    d = np.maximum(np.hypot(n - position_ne_m[0], e - position_ne_m[1]) - 0.5 * res, 1e-3)
    return cast(_Cells, (window, ii, jj, n, e, d))


def _two_closest(
    cells: _Cells | None,
    r_obs_m: float,
    mode: ObstacleMode,
) -> ClosestObstacles:
    if cells is None:
        return _NONE
    window, ii, jj, n, e, d = cells
    near = d <= r_obs_m
    if not np.any(near):
        return _NONE
    n, e, d = n[near], e[near], d[near]
    if mode is ObstacleMode.CELLS:
        k = min(2, d.size)
        idx = np.argpartition(d, k - 1)[:k] if d.size > k else np.arange(d.size)
        idx = idx[np.argsort(d[idx], kind="stable")]
    else:
        labels, _ = ndimage.label(window, structure=_EIGHT)
        lab = labels[ii[near], jj[near]]
        order = np.argsort(d, kind="stable")
        # First occurrence of each label in distance order = that component's closest cell.
        _, first = np.unique(lab[order], return_index=True)
        idx = order[np.sort(first)][:2]
    return ClosestObstacles(np.stack([n[idx], e[idx]], axis=1), d[idx])


def _all_within(
    cells: _Cells | None,
    radius_m: float,
) -> ClosestObstacles:
    if cells is None:
        return _NONE
    _, _, _, n, e, d = cells
    keep = d <= radius_m
    order = np.argsort(d[keep], kind="stable")
    return ClosestObstacles(np.stack([n[keep], e[keep]], axis=1)[order], d[keep][order])


def closest_obstacles(
    occupied: NDArray[np.bool_],
    spec: GridSpec,
    position_ne_m: Vec,
    r_obs_m: float,
    mode: ObstacleMode = ObstacleMode.CELLS,
) -> ClosestObstacles:
    """The two closest obstacles (occupied cells) within ``r_obs_m`` of the vehicle.

    An exact nearest-neighbour search restricted to the R_OBS window: the map changes with
    every scan, so a KD-tree over the whole map would have to be rebuilt each tick, whereas
    the window holds at most (2 R_OBS / res)^2 cells. In ``DISTINCT`` mode the occupied cells of
    the window are labelled into 8-connected components (``scipy.ndimage.label``) and the
    closest cell of each of the two closest components is returned.
    """
    return _two_closest(_window(occupied, spec, position_ne_m, r_obs_m), r_obs_m, mode)


def observe(
    occupied: NDArray[np.bool_],
    spec: GridSpec,
    position_ne_m: Vec,
    r_obs_m: float,
    within_m: float,
    mode: ObstacleMode = ObstacleMode.CELLS,
) -> tuple[ClosestObstacles, ClosestObstacles]:
    """:func:`closest_obstacles` and :func:`occupied_within` ``within_m`` from one pass over
    the map window (the planner needs both every tick)."""
    if mode is ObstacleMode.DISTINCT and within_m > r_obs_m:
        # Components are labelled on the window: a larger one could join two of them.
        return (
            closest_obstacles(occupied, spec, position_ne_m, r_obs_m, mode),
            occupied_within(occupied, spec, position_ne_m, within_m),
        )
    cells = _window(occupied, spec, position_ne_m, max(r_obs_m, within_m))
    return _two_closest(cells, r_obs_m, mode), _all_within(cells, within_m)


def _unit(v: Vec) -> Vec:
    norm = float(np.hypot(v[0], v[1]))
    if norm < _EPS:
        return np.zeros(2)
    return v / norm


def per_obstacle_heading(position_ne_m: Vec, target_ne_m: Vec, obstacle_ne_m: Vec) -> Vec:
    """Heading u_UAV_i for one obstacle, Eqs. 2-6."""
    u_o2t = _unit(target_ne_m - obstacle_ne_m)  # Eq. 2
    u_p2o = _unit(obstacle_ne_m - position_ne_m)  # Eq. 3
    u_t2p = _unit(target_ne_m - position_ne_m)  # Eq. 4 (points UAV -> target)
    # Eq. 5: signed angle from u_P2O to u_O2T, in (-pi, pi].
    cross = u_p2o[0] * u_o2t[1] - u_p2o[1] * u_o2t[0]
    dot = u_p2o[0] * u_o2t[0] + u_p2o[1] * u_o2t[1]
    theta = float(np.arctan2(cross, dot))
    if abs(theta) >= 0.5 * np.pi:  # Eq. 6, "otherwise": obstacle not in the way
        return u_t2p
    # Eq. 6: perpendicular to u_P2O on the side of the target. The rotation of (n, e) by
    # +90 deg in the n-e plane is (-e, n); theta == 0 (target dead behind) takes that side.
    side = 1.0 if theta >= 0.0 else -1.0
    return np.array([-side * u_p2o[1], side * u_p2o[0]])


@dataclass(frozen=True)
class AvoidanceCommand:
    """Output of the vector field for one tick.

    Parameters
    ----------
    velocity_ne_m_s
        V_UAV_T, the target velocity before the dynamics filter (Eq. 11) [m/s].
    heading_ne
        u_UAV_T, unit heading (Eq. 9).
    speed_limit_m_s
        V_a, the allowed speed (Eq. 10, and the arrival limit) [m/s].
    d1_m
        Distance to the closest obstacle, inf if none [m].
    push_back
        lambda of Eq. 8.
    """

    velocity_ne_m_s: Vec
    heading_ne: Vec
    speed_limit_m_s: float
    d1_m: float
    push_back: float


def sigmoid_speed(d1_m: float, v_max_m_s: float, d_prox_m: float, k_per_m: float) -> float:
    """Allowed speed V_a, Eq. 10 [m/s]."""
    if not np.isfinite(d1_m):
        return v_max_m_s
    x = k_per_m * (d_prox_m - d1_m)
    if x > 700.0:  # exp overflow: speed is zero to double precision
        return 0.0
    return float(v_max_m_s / (1.0 + np.exp(x)))


def ahead_distance(obstacles: ClosestObstacles, position_ne_m: Vec, heading_ne: Vec) -> float:
    """How far ahead of ``heading_ne`` the known obstacles are, for the speed limit [m].

    Each obstacle at distance ``d`` and angle ``a`` off the heading counts as ``d / cos(a)``
    (the distance along the heading to the line through it square to the heading); those
    abeam or behind do not count. Straight ahead this is ``d``; a wall parallel to the heading
    at offset ``w`` counts as ``2 w`` at the closest. inf if none is ahead or the heading is
    zero.
    """
    h = _unit(heading_ne)
    if obstacles.count == 0 or not np.any(h):
        return float("inf")
    diff = obstacles.points_ne_m - position_ne_m
    norm = np.maximum(np.hypot(diff[:, 0], diff[:, 1]), _EPS)
    cos = (diff @ h) / norm
    ahead = cos > 1e-3
    if not np.any(ahead):
        return float("inf")
    return float(np.min(obstacles.distances_m[ahead] / cos[ahead]))


def corridor_distance(
    obstacles: ClosestObstacles, position_ne_m: Vec, heading_ne: Vec, half_width_m: float
) -> float:
    """How far the vehicle can fly along ``heading_ne`` before a disc of ``half_width_m``
    round it touches one of the known obstacles, for the speed limit [m].

    An obstacle ``x`` ahead and ``y`` abeam of the heading is met after
    ``x - sqrt(w^2 - y^2)`` when ``|y| < w``; those farther abeam, or behind, are never
    met. A wall alongside does not slow the vehicle at all (``ahead_distance`` counts it as
    twice its offset), one across its way does. inf if none is met or the heading is zero.
    """
    h = _unit(heading_ne)
    if obstacles.count == 0 or not np.any(h):
        return float("inf")
    diff = obstacles.points_ne_m - position_ne_m
    along = diff @ h
    across = np.abs(diff[:, 0] * h[1] - diff[:, 1] * h[0])
    met = (across < half_width_m) & (along > 0.0)
    if not np.any(met):
        return float("inf")
    reach = along[met] - np.sqrt(half_width_m**2 - across[met] ** 2)
    return float(max(np.min(reach), 0.0))


def balanced_away(obstacles: ClosestObstacles, position_ne_m: Vec, d_prox_m: float) -> Vec:
    """Push-back direction of ``PushBack.BALANCED``, scaled to at most 1.

    The weighted mean of the unit vectors away from every obstacle inside ``d_prox_m``,
    weights ``d_prox / d - 1``: a single wall gives the unit vector away from it, the two walls
    of a passage cancel at its middle. Zero if none is inside D_prox.
    """
    inside = obstacles.distances_m < d_prox_m
    if not np.any(inside):
        return np.zeros(2)
    diff = position_ne_m - obstacles.points_ne_m[inside]
    away = diff / np.maximum(np.hypot(diff[:, 0], diff[:, 1]), _EPS)[:, None]
    w = d_prox_m / np.maximum(obstacles.distances_m[inside], _EPS) - 1.0
    total = float(np.sum(w))
    if total <= _EPS:
        return np.zeros(2)
    mean: Vec = (w @ away) / total
    return mean


def avoidance_command(
    position_ne_m: Vec,
    target_ne_m: Vec,
    obstacles: ClosestObstacles,
    v_max_m_s: float,
    d_prox_m: float,
    k_per_m: float,
    arrival_speed_limit_m_s: float = float("inf"),
    speed_distance: Callable[[Vec], float] | None = None,
    push_obstacles: ClosestObstacles | None = None,
    push_prox_m: float | None = None,
) -> AvoidanceCommand:
    """The vector field of Eqs. 2-11 for one tick.

    Parameters
    ----------
    position_ne_m, target_ne_m
        Vehicle P_P and target P_T (north, east) [m].
    obstacles
        The closest obstacles, from :func:`closest_obstacles`.
    v_max_m_s, d_prox_m, k_per_m
        V_max, D_prox and the sigmoid steepness k.
    arrival_speed_limit_m_s
        Extra cap on V_a so that the vehicle can stop at a waypoint it must reach [m/s].
    speed_distance
        If given, Eq. 10 reads ``speed_distance(heading)``, the obstacle distance along the
        field's heading (e.g. :func:`corridor_distance`, ``SpeedLimit.CORRIDOR``), instead
        of D_1.
    push_obstacles
        If given, the push-back of Eq. 9 points along :func:`balanced_away` of these
        obstacles instead of away from the closest one (``PushBack.BALANCED``).
    push_prox_m
        If given, the distance inside which the push-back acts (Eq. 8), instead of D_prox.
    """
    u_t2p = _unit(target_ne_m - position_ne_m)
    if obstacles.count == 0:
        heading = u_t2p
        push = 0.0
        v_a = v_max_m_s
    else:
        p1 = obstacles.points_ne_m[0]
        d1 = float(obstacles.distances_m[0])
        u1 = per_obstacle_heading(position_ne_m, target_ne_m, p1)
        if obstacles.count == 2:
            d2 = float(obstacles.distances_m[1])
            u2 = per_obstacle_heading(position_ne_m, target_ne_m, obstacles.points_ne_m[1])
            fused = _unit(u1 * d2 + u2 * d1)  # Eq. 7
            u_c = fused if np.any(fused) else u1
        else:
            u_c = u1
        d_push = d_prox_m if push_prox_m is None else push_prox_m
        push = d_push / max(d1, _EPS) if d1 < d_push else 0.0  # Eq. 8
        away = -_unit(p1 - position_ne_m)  # u_-H2T: away from the closest obstacle
        if push_obstacles is not None:
            away = balanced_away(push_obstacles, position_ne_m, d_push)
        heading = _unit(push * away + u_c)  # Eq. 9
        d_speed = d1 if speed_distance is None else speed_distance(heading)
        v_a = sigmoid_speed(d_speed, v_max_m_s, d_prox_m, k_per_m)  # Eq. 10
    v_a = min(v_a, arrival_speed_limit_m_s)
    return AvoidanceCommand(
        velocity_ne_m_s=heading * v_a,  # Eq. 11
        heading_ne=heading,
        speed_limit_m_s=v_a,
        d1_m=obstacles.d1_m,
        push_back=push,
    )


def braking_speed(distance_m: float, accel_m_s2: float, latency_s: float) -> float:
    """Largest speed towards an obstacle ``distance_m`` away from which a vehicle that
    reacts after ``latency_s`` and then brakes at ``accel_m_s2`` still stops short of it:
    v t + v^2 / (2 a) = d  ->  v = a (sqrt(t^2 + 2 d / a) - t)  [m/s]."""
    if distance_m <= 0.0:
        return 0.0
    a, t = accel_m_s2, latency_s
    return float(a * (np.sqrt(t * t + 2.0 * distance_m / a) - t))


def occupied_within(
    occupied: NDArray[np.bool_], spec: GridSpec, position_ne_m: Vec, radius_m: float
) -> ClosestObstacles:
    """Every occupied cell within ``radius_m`` (distance to the cell's edge), nearest first."""
    return _all_within(_window(occupied, spec, position_ne_m, radius_m), radius_m)


def limit_approach(
    velocity_ne_m_s: Vec,
    position_ne_m: Vec,
    obstacles: ClosestObstacles,
    margin_m: float,
    accel_m_s2: float,
    latency_s: float,
    iterations: int = 4,
    measured_ne_m_s: Vec | None = None,
    overdrive: float = 0.0,
    band_m: float | None = None,
) -> Vec:
    """Cap the part of a command that closes on each obstacle at the braking speed for the
    distance left beyond ``margin_m``; the tangential part is kept.

    The paper's sigmoid (Eq. 10) assumes the vehicle follows the command at once; a PX4
    multirotor needs about a second and several metres to stop from 5 m/s (PX4_FACTS.md), so
    without this the vector field turns away too late (measured in the simulator: the vehicle
    slid into a door frame at 4 m/s, and into room corners). Each pass removes the largest
    excess; a few passes satisfy every obstacle of a wall or a corner.

    The vehicle follows a command with a lag (PX4's velocity loop accelerates at
    ``MPC_XY_VEL_P_ACC`` times the velocity error, ~0.8 s to settle), so a command that only
    follows the braking curve leaves the vehicle itself above it, by more than 1 m/s
    (measured: into a wall at 1.4 m/s). With ``measured_ne_m_s``, the vehicle's own velocity,
    each obstacle's cap is lowered by ``overdrive`` times the amount the vehicle's approach
    speed exceeds the curve, down to a reverse of at most that approach speed: the velocity
    loop then brakes as hard as the excess needs.

    Each cell taken alone is a wall square to the line to it, so a wall alongside the
    vehicle, 2.5 m off, capped a 5 m/s flight past it at 3.8 m/s through the cells ~45
    degrees ahead, which the vehicle would never reach. With ``band_m``, only the cells the
    vehicle could meet going from its measured velocity to the command count: those less
    than ``band_m`` (to the cell's edge) off either line, ahead of the vehicle or abeam, and
    those between the two lines (:func:`_in_band`).
    """
    v = np.array(velocity_ne_m_s, dtype=np.float64)
    if obstacles.count == 0:
        return v
    if band_m is not None:
        obstacles = _in_band(obstacles, position_ne_m, band_m, v, measured_ne_m_s)
        if obstacles.count == 0:
            return v
    diff = obstacles.points_ne_m - position_ne_m
    u = diff / np.maximum(np.hypot(diff[:, 0], diff[:, 1]), 1e-9)[:, None]
    dist = np.maximum(obstacles.distances_m - margin_m, 0.0)
    a, t = accel_m_s2, latency_s
    allowed = a * (np.sqrt(t * t + 2.0 * dist / a) - t)
    if measured_ne_m_s is not None and overdrive > 0.0:
        approach = u @ np.asarray(measured_ne_m_s, dtype=np.float64)
        over = np.maximum(approach - allowed, 0.0)
        allowed = np.maximum(allowed - overdrive * over, -np.maximum(approach, 0.0))
    for _ in range(iterations):
        excess = u @ v - allowed
        k = int(np.argmax(excess))
        if excess[k] <= 1e-12:
            break
        v -= excess[k] * u[k]
    return v


def _in_band(
    obstacles: ClosestObstacles,
    position_ne_m: Vec,
    band_m: float,
    command_ne_m_s: Vec,
    measured_ne_m_s: Vec | None,
) -> ClosestObstacles:
    """The obstacles the vehicle could meet going from its measured velocity to its command:
    within ``band_m`` (to the cell edge, as ``distances_m``) of the ray from the vehicle along
    either, abeam or ahead, not behind; and those between the two rays, which a vehicle
    turning from one to the other sweeps (measured: flying north at 2.9 m/s, commanded east,
    it curved into the rack end that neither ray passed within the band; factory, seed 2).
    A zero direction keeps nothing; an obstacle inside ``band_m`` of the vehicle is kept
    always."""
    diff = obstacles.points_ne_m - position_ne_m
    edge = np.maximum(np.hypot(diff[:, 0], diff[:, 1]) - obstacles.distances_m, 0.0)
    keep = obstacles.distances_m < band_m
    rays = []
    for direction in (command_ne_m_s, measured_ne_m_s):
        if direction is None:
            continue
        h = _unit(np.asarray(direction, dtype=np.float64))
        if not np.any(h):
            continue
        rays.append(h)
        along = diff @ h
        across = np.abs(diff[:, 0] * h[1] - diff[:, 1] * h[0])
        keep |= (along > -edge) & (across - edge < band_m)
    if len(rays) == 2 and float(rays[0] @ rays[1]) > -0.99:
        # The wedge between the rays (the smaller angle; none when they are opposed, the
        # vehicle then brakes along the measured ray).
        h1, h2 = rays
        turn = 1.0 if h1[0] * h2[1] - h1[1] * h2[0] >= 0.0 else -1.0
        left_of_1 = turn * (h1[0] * diff[:, 1] - h1[1] * diff[:, 0]) >= 0.0
        right_of_2 = turn * (diff[:, 0] * h2[1] - diff[:, 1] * h2[0]) >= 0.0
        keep |= left_of_1 & right_of_2 & (diff @ (h1 + h2) > 0.0)
    return ClosestObstacles(obstacles.points_ne_m[keep], obstacles.distances_m[keep])
