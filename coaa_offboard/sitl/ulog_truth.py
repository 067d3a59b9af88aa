"""What truly happened in a PX4 SITL flight, from the SIH ground truth PX4 logs in its ULog.

PX4 SITL logs the SIH's ``vehicle_local_position_groundtruth`` at 50 Hz (``logged_topics.cpp``,
SITL boards). Its frame is the SIH's: origin at ``SIH_LOC_LAT0/LON0`` (``ref_lat/ref_lon``),
where the vehicle boots, down from ``SIH_LOC_H0``, the ground. The estimator's
``vehicle_local_position`` has an origin of its own (EKF2 sets it from the first GPS fixes),
so the estimate and the truth differ by an origin offset plus the estimation error: both are
reported (``estimator``). The world sits in the truth frame (the world's ``start`` at the
SIH origin), as the simulated rangefinder sees it.

:func:`flight_truth` is ``--sim``'s truth accounting
(:class:`coaa_offboard.sim.clearance.ClearanceTally`: airborne above 0.3 m, contact below
the vehicle radius) on the ULog's samples, plus the take-off, landing and arm-to-disarm
durations of each armed interval; :func:`stop_report` measures a stop from the moment a
signal was sent.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coaa_offboard.mission.geo import geodetic_to_ned
from coaa_offboard.sim.clearance import AIRBORNE_M, ClearanceTally
from coaa_offboard.sim.world import World

GROUNDTRUTH_TOPIC = "vehicle_local_position_groundtruth"
ESTIMATE_TOPIC = "vehicle_local_position"
STATUS_TOPIC = "vehicle_status"
ARMED = 2
NAV_OFFBOARD, NAV_TAKEOFF, NAV_LAND, NAV_HOLD = 14, 17, 18, 4
REST_SPEED_M_S = 0.5
"""Horizontal speed [m/s] below which the vehicle counts as at rest. PX4's HOLD wanders at
0.1-0.4 m/s on SITL (it holds the estimate, which drifts), so a stricter bound never holds."""

Array = NDArray[np.float64]


@dataclass
class Track:
    """Time series from one or more ULogs of one PX4 run (times [s] on PX4's boot clock)."""

    t_s: Array = field(default_factory=lambda: np.zeros(0))
    ned_m: Array = field(default_factory=lambda: np.zeros((0, 3)))
    vel_ned_m_s: Array = field(default_factory=lambda: np.zeros((0, 3)))
    est_t_s: Array = field(default_factory=lambda: np.zeros(0))
    est_ned_m: Array = field(default_factory=lambda: np.zeros((0, 3)))
    status_t_s: Array = field(default_factory=lambda: np.zeros(0))
    nav_state: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    arming_state: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    truth_ref: tuple[float, float, float] | None = None
    """(lat_deg, lon_deg, alt_m) of the truth frame's origin."""
    est_ref: tuple[float, float, float] | None = None
    """(lat_deg, lon_deg, alt_m) of the estimator's origin (its last value)."""

    @property
    def altitude_m(self) -> Array:
        return -self.ned_m[:, 2]

    def window(self, t0_s: float | None, t1_s: float | None) -> Track:
        """The samples with ``t0_s <= t <= t1_s`` (None: open)."""
        lo = -math.inf if t0_s is None else t0_s
        hi = math.inf if t1_s is None else t1_s

        def sel(t: Array) -> NDArray[np.bool_]:
            return (t >= lo) & (t <= hi)

        g, e, s = sel(self.t_s), sel(self.est_t_s), sel(self.status_t_s)
        return Track(
            self.t_s[g], self.ned_m[g], self.vel_ned_m_s[g], self.est_t_s[e], self.est_ned_m[e],
            self.status_t_s[s], self.nav_state[s], self.arming_state[s],
            self.truth_ref, self.est_ref,
        )  # fmt: skip


def load_track(paths: Sequence[Path]) -> Track:
    """The ground truth, estimate and vehicle status of ``paths`` (ULogs of one PX4 run).

    Raises
    ------
    ValueError
        A ULog without the ground-truth topic (not a SIH SITL log).
    """
    from pyulog import ULog

    parts: list[Track] = []
    for path in paths:
        ulog = ULog(str(path), [GROUNDTRUTH_TOPIC, ESTIMATE_TOPIC, STATUS_TOPIC])
        names = {d.name for d in ulog.data_list}
        if GROUNDTRUTH_TOPIC not in names:
            raise ValueError(f"{path}: no {GROUNDTRUTH_TOPIC} (a PX4 SITL SIH ULog has it)")
        g = ulog.get_dataset(GROUNDTRUTH_TOPIC).data
        tr = Track(
            t_s=g["timestamp"] * 1e-6,
            ned_m=np.column_stack([g["x"], g["y"], g["z"]]).astype(np.float64),
            vel_ned_m_s=np.column_stack([g["vx"], g["vy"], g["vz"]]).astype(np.float64),
            truth_ref=(float(g["ref_lat"][-1]), float(g["ref_lon"][-1]), float(g["ref_alt"][-1])),
        )
        if ESTIMATE_TOPIC in names:
            e = ulog.get_dataset(ESTIMATE_TOPIC).data
            tr.est_t_s = e["timestamp"] * 1e-6
            tr.est_ned_m = np.column_stack([e["x"], e["y"], e["z"]]).astype(np.float64)
            if bool(e["xy_global"][-1]):
                tr.est_ref = (float(e["ref_lat"][-1]), float(e["ref_lon"][-1]),
                              float(e["ref_alt"][-1]))  # fmt: skip
        if STATUS_TOPIC in names:
            s = ulog.get_dataset(STATUS_TOPIC).data
            tr.status_t_s = s["timestamp"] * 1e-6
            tr.nav_state = s["nav_state"].astype(np.int64)
            tr.arming_state = s["arming_state"].astype(np.int64)
        parts.append(tr)
    if not parts:
        return Track()
    out = Track(
        t_s=np.concatenate([p.t_s for p in parts]),
        ned_m=np.concatenate([p.ned_m for p in parts]),
        vel_ned_m_s=np.concatenate([p.vel_ned_m_s for p in parts]),
        est_t_s=np.concatenate([p.est_t_s for p in parts]),
        est_ned_m=np.concatenate([p.est_ned_m for p in parts]),
        status_t_s=np.concatenate([p.status_t_s for p in parts]),
        nav_state=np.concatenate([p.nav_state for p in parts]),
        arming_state=np.concatenate([p.arming_state for p in parts]),
        truth_ref=parts[-1].truth_ref,
        est_ref=next((p.est_ref for p in reversed(parts) if p.est_ref is not None), None),
    )
    order = np.argsort(out.t_s, kind="stable")
    out.t_s, out.ned_m, out.vel_ned_m_s = out.t_s[order], out.ned_m[order], out.vel_ned_m_s[order]
    return out


def _r(x: float, nd: int = 3) -> float | None:
    return round(float(x), nd) if math.isfinite(x) else None


def armed_intervals(track: Track) -> list[tuple[float, float | None]]:
    """(arm time, disarm time or None) [s] from ``vehicle_status``."""
    out: list[tuple[float, float | None]] = []
    armed_since: float | None = None
    for t, a in zip(track.status_t_s, track.arming_state, strict=True):
        if a == ARMED and armed_since is None:
            armed_since = float(t)
        elif a != ARMED and armed_since is not None:
            out.append((armed_since, float(t)))
            armed_since = None
    if armed_since is not None:
        out.append((armed_since, None))
    return out


def _first_time(t: Array, cond: NDArray[np.bool_]) -> float | None:
    k = np.flatnonzero(cond)
    return float(t[k[0]]) if k.size else None


def _at(track: Track, t_s: float) -> Array:
    k = int(np.clip(np.searchsorted(track.t_s, t_s), 0, track.t_s.size - 1))
    out: Array = track.ned_m[k]
    return out


def interval_report(
    track: Track, t_arm: float, t_disarm: float | None, altitude_m: float
) -> dict[str, Any]:
    """Durations of one armed interval, by the ground truth and PX4's modes.

    ``takeoff_s``: arming to the first OFFBOARD (the app's take-off phase);
    ``takeoff_altitude_m``: the true altitude then; ``climb_90_s``: arming to 90 % of
    ``altitude_m``; ``offboard_altitude_m``: the true altitude's range in OFFBOARD from 3 s
    after it began; ``landing_s``: the first switch to LAND to disarm; ``landing_drift_m``:
    horizontal distance from where LAND began to the touchdown (the last airborne sample);
    ``armed_s``: arming to disarm.
    """
    win = track.window(t_arm, t_disarm)
    out: dict[str, Any] = {
        "armed_s": None if t_disarm is None else _r(t_disarm - t_arm, 2),
        "takeoff_s": None,
        "takeoff_altitude_m": None,
        "climb_90_s": None,
        "offboard_altitude_m": None,
        "landing_s": None,
        "landing_drift_m": None,
        "max_altitude_m": _r(float(win.altitude_m.max()), 2) if win.t_s.size else None,
    }
    if win.t_s.size == 0:
        return out
    t90 = _first_time(win.t_s, win.altitude_m >= 0.9 * altitude_m)
    if t90 is not None:
        out["climb_90_s"] = _r(t90 - t_arm, 2)
    t_off = _first_time(win.status_t_s, win.nav_state == NAV_OFFBOARD)
    if t_off is not None:
        out["takeoff_s"] = _r(t_off - t_arm, 2)
        out["takeoff_altitude_m"] = _r(float(-_at(win, t_off)[2]), 2)
        off = win.nav_state == NAV_OFFBOARD
        t_end = _first_time(win.status_t_s, ~off & (win.status_t_s > t_off))
        follow = win.window(t_off + 3.0, t_end)
        if follow.t_s.size:
            alt = follow.altitude_m
            out["offboard_altitude_m"] = [_r(float(alt.min()), 2), _r(float(alt.max()), 2)]
    t_land = _first_time(win.status_t_s, win.nav_state == NAV_LAND)
    if t_land is not None:
        if t_disarm is not None:
            out["landing_s"] = _r(t_disarm - t_land, 2)
        after = win.window(t_land, None)
        air = after.altitude_m > AIRBORNE_M
        if air.any():
            touchdown = after.ned_m[np.flatnonzero(air)[-1]]
            start = _at(track, t_land)
            out["landing_drift_m"] = _r(math.hypot(*(touchdown[:2] - start[:2])), 2)
    return out


def estimator_report(track: Track) -> dict[str, Any]:
    """The estimator's origin against the truth's, and the estimate's horizontal error while
    airborne (estimate in its frame minus truth in the SIH's: what the app flies on)."""
    out: dict[str, Any] = {"origin_offset_ne_m": None, "error_p50_m": None, "error_max_m": None}
    if track.truth_ref is not None and track.est_ref is not None:
        n, e = geodetic_to_ned(track.est_ref[0], track.est_ref[1], track.truth_ref[0],
                               track.truth_ref[1])  # fmt: skip
        out["origin_offset_ne_m"] = [_r(n), _r(e)]
    if track.est_t_s.size and track.t_s.size > 1:
        tn = np.interp(track.est_t_s, track.t_s, track.ned_m[:, 0])
        te = np.interp(track.est_t_s, track.t_s, track.ned_m[:, 1])
        ta = -np.interp(track.est_t_s, track.t_s, track.ned_m[:, 2])
        air = ta > 1.0
        if air.any():
            err = np.hypot(track.est_ned_m[air, 0] - tn[air], track.est_ned_m[air, 1] - te[air])
            out["error_p50_m"] = _r(float(np.percentile(err, 50)))
            out["error_max_m"] = _r(float(err.max()))
    return out


def flight_truth(
    track: Track,
    world: World,
    offset_ne_m: tuple[float, float],
    radius_m: float,
    altitude_m: float,
) -> dict[str, Any]:
    """``summary.json``'s truth fields for the samples of ``track``.

    Returns ``collisions``, ``min_clearance_m`` (None when nothing was airborne),
    ``truth_samples``, ``truth_source``, and ``truth`` (per armed interval: durations; the
    estimator's origin and error).
    """
    tally = ClearanceTally(world, offset_ne_m, radius_m)
    if track.t_s.size:
        tally.add_many(track.ned_m[:, 0], track.ned_m[:, 1], track.altitude_m)
    t = tally.truth
    return {
        "collisions": t.collisions,
        "min_clearance_m": _r(t.min_clearance_m),
        "truth_samples": t.samples,
        "truth_source": f"ULog {GROUNDTRUTH_TOPIC} (SIH)",
        "truth": {
            "intervals": [
                interval_report(track, a, d, altitude_m) for a, d in armed_intervals(track)
            ],
            "estimator": estimator_report(track),
            "vehicle_radius_m": radius_m,
        },
    }


HOLD_AFTER_REST_S = 3.0
"""How long after coming to rest still belongs to the stop [s] (a swing back shows there)."""


def stop_report(track: Track, t_signal_s: float, window_s: float = 25.0) -> dict[str, Any]:
    """How the vehicle stopped after a signal at PX4 time ``t_signal_s`` [s], by the truth.

    Over ``window_s`` after the signal (or until disarm): ``speed_m_s`` at the signal;
    ``rest_after_s`` until the horizontal speed stayed below :data:`REST_SPEED_M_S` to the end
    of the window (at least 1 s); ``rest_distance_m`` from the signal point to the rest point.
    Over *the stop*, from the signal to :data:`HOLD_AFTER_REST_S` after the rest (the whole
    window if it never rested): ``overshoot_m`` the largest distance past the signal point
    along the direction of travel, ``reversal_m`` the largest distance flown back from the
    farthest point so far, ``height_loss_m`` the signal's altitude minus the lowest one.
    Over the whole window, what PX4's HOLD did after the stop (it holds an estimate that
    drifts): ``window_reversal_m``, ``max_distance_m`` from the signal point,
    ``height_gain_m``, ``window_height_loss_m``.
    """
    win = track.window(t_signal_s, t_signal_s + window_s)
    for _, d in armed_intervals(track):
        if d is not None and d > t_signal_s:
            win = win.window(None, d)
            break
    out: dict[str, Any] = {"t_signal_s": _r(t_signal_s)}
    if win.t_s.size < 2:
        return {**out, "error": "no ground truth after the signal"}
    p0 = win.ned_m[0]
    v0 = win.vel_ned_m_s[0, :2]
    speed0 = float(np.hypot(*v0))
    u = v0 / speed0 if speed0 > 1e-3 else np.array([1.0, 0.0])
    rel = win.ned_m[:, :2] - p0[:2]
    along = rel @ u
    back = np.maximum.accumulate(along) - along
    speed = np.hypot(win.vel_ned_m_s[:, 0], win.vel_ned_m_s[:, 1])
    # At rest from the last time it moved faster than REST_SPEED_M_S, if at least 1 s of
    # the window follows (a pause before a swing back is not rest).
    fast = np.flatnonzero(speed >= REST_SPEED_M_S)
    k_rest = 0 if fast.size == 0 else int(fast[-1]) + 1
    rest_t: float | None = None
    if k_rest < win.t_s.size and win.t_s[-1] - win.t_s[k_rest] >= 1.0:
        rest_t = float(win.t_s[k_rest])
    stop = win.t_s <= (math.inf if rest_t is None else rest_t + HOLD_AFTER_REST_S)
    alt0 = float(-p0[2])
    out.update(
        speed_m_s=_r(speed0, 2),
        rest_after_s=None if rest_t is None else _r(rest_t - t_signal_s, 2),
        rest_distance_m=None
        if rest_t is None
        else _r(float(np.hypot(*(_at(win, rest_t)[:2] - p0[:2]))), 2),
        overshoot_m=_r(float(along[stop].max()), 2),
        reversal_m=_r(float(back[stop].max()), 2),
        height_loss_m=_r(alt0 - float(win.altitude_m[stop].min()), 2),
        window_s=_r(float(win.t_s[-1] - t_signal_s), 2),
        window_reversal_m=_r(float(back.max()), 2),
        max_distance_m=_r(float(np.hypot(rel[:, 0], rel[:, 1]).max()), 2),
        height_gain_m=_r(float(win.altitude_m.max()) - alt0, 2),
        window_height_loss_m=_r(alt0 - float(win.altitude_m.min()), 2),
    )
    return out
