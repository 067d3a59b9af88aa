"""``coaa-bench vehicle``: replay recorded PX4 SITL experiments through the vehicle model.

The recording (``coaa_offboard/data/px4_sitl_runs``, trimmed from real PX4 SITL with the SIH
quadrotor, see its README.md) lists what the controlling program commanded and when. Each
experiment chain is replayed from the recorded state at its start: the same setpoints at
the same times are fed to :class:`~coaa_offboard.sim.vehicle.VehicleModel`, the model is
sampled at the recorded times, and its horizontal velocity is compared with PX4's estimate
(LOCAL_POSITION_NED) and with the SIH ground truth. For stale-setpoint and HOLD cases the
travel past the reference point is compared with the recording as well.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from importlib import resources
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coaa_offboard.sim.vehicle import Setpoint, VehicleModel, VehicleParams

FloatArray = NDArray[np.float64]

#: PX4 switches to HOLD 25-29 ms after ``offboard.stop()`` (CURRENT_MODE in the recording).
HOLD_SWITCH_DELAY_S = 0.027

#: Chains of consecutive segments replayed together (controller memory carries over).
#: The first name starts the chain from the recorded state, the last ends before ``settle``.
CHAINS: tuple[tuple[str, ...], ...] = (
    ("E1a_up", "E1a_down"),
    ("E1b_up", "E1b_down"),
    ("E1c_north", "E1c_east", "E1c_down"),
    ("E1d_up", "E1d_down"),
    ("E1e_up", "E1e_down"),
    ("E3c_accel", "E3c_frozen", "E3c_recover"),
    ("E3a_accel", "E3a_stale_sent", "E3a_recover"),
    ("E3b_accel", "E3b_stale_sent", "E3b_recover"),
    ("E3d_accel", "E3d_stale_sent", "E3d_recover"),
    ("E4c_accel", "E4c_stop_call", "E4c_end"),
)

#: Segments whose velocity response is scored (RMS), and the travel cases.
STEP_SEGMENTS = (
    "E1a_up", "E1a_down", "E1b_up", "E1b_down", "E1c_north", "E1c_east", "E1c_down",
    "E1d_up", "E1d_down", "E1e_up", "E1e_down",
)  # fmt: skip
TRAVEL_SEGMENTS = ("E3c_frozen", "E3a_stale_sent", "E3b_stale_sent", "E3d_stale_sent",
                   "E4c_stop_call")  # fmt: skip


@dataclass(frozen=True)
class Track:
    """A recorded time series: times [s], NED positions [m] and velocities [m/s], (N, 3)."""

    t_s: FloatArray
    position_ned_m: FloatArray
    velocity_ned_m_s: FloatArray

    def at(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """Linearly interpolated position and velocity at ``t_s``."""
        pos = np.array([np.interp(t_s, self.t_s, self.position_ned_m[:, i]) for i in range(3)])
        vel = np.array([np.interp(t_s, self.t_s, self.velocity_ned_m_s[:, i]) for i in range(3)])
        return pos, vel

    def window(self, t0_s: float, t1_s: float) -> Track:
        keep = (self.t_s >= t0_s) & (self.t_s < t1_s)
        return Track(self.t_s[keep], self.position_ned_m[keep], self.velocity_ned_m_s[keep])


@dataclass(frozen=True)
class Recording:
    """The recorded experiments: program events, PX4's estimate and SIH ground truth."""

    events: tuple[dict[str, Any], ...]
    estimate: Track
    truth: Track

    def event(self, name: str) -> dict[str, Any]:
        for ev in self.events:
            if ev["ev"] == name:
                return ev
        raise KeyError(f"no event {name!r} in the recording")

    def next_event_time(self, t_s: float) -> float:
        """Time of the first event strictly after ``t_s`` that is not an ``app_mode`` note."""
        for ev in self.events:
            if (
                ev["t"] > t_s + 1e-6
                and ev["ev"] not in ("app_mode",)
                and not (ev["ev"].endswith(("_frozen", "_stop_ok", "_app_mode_hold")))
            ):
                return float(ev["t"])
        return math.inf


@dataclass(frozen=True)
class SegmentResult:
    """Model against recording on one segment.

    ``rms_*`` are RMS horizontal velocity errors [m/s]; ``travel_*`` the furthest
    along-track travel past the reference point [m] and ``hold_*`` the along-track offset
    at the segment's end [m] (NaN for step segments).
    """

    name: str
    duration_s: float
    rms_estimate_m_s: float
    rms_truth_m_s: float
    travel_model_m: float
    travel_recorded_m: float
    hold_model_m: float
    hold_recorded_m: float


def _read_track(name: str) -> Track:
    path = resources.files("coaa_offboard") / "data" / "px4_sitl_runs" / name
    with path.open("r", encoding="utf-8") as f:
        data = np.loadtxt(f, delimiter=",", skiprows=1, dtype=np.float64)
    return Track(data[:, 0].copy(), data[:, 1:4].copy(), data[:, 4:7].copy())


def load_recording() -> Recording:
    """Load the packaged recording (``coaa_offboard/data/px4_sitl_runs``)."""
    base = resources.files("coaa_offboard") / "data" / "px4_sitl_runs"
    with (base / "offboard_experiments.jsonl").open("r", encoding="utf-8") as f:
        events = tuple(json.loads(line) for line in f if line.strip())
    return Recording(
        events=events,
        estimate=_read_track("offboard_local_position_ned.csv"),
        truth=_read_track("offboard_ground_truth.csv"),
    )


def _setpoint_for(
    ev: dict[str, Any], previous: Setpoint, shift_ne_m: tuple[float, float]
) -> Setpoint:
    """The setpoint the program streamed from event ``ev`` on.

    Position setpoints are moved by ``shift_ne_m`` (model minus recorded position at the
    switch), so that "2 m ahead" stays 2 m ahead of the model whatever its drift so far.
    """
    name = ev["ev"]
    if name.endswith("_stale_sent"):
        return Setpoint.position(
            ev["sp_n"] + shift_ne_m[0],
            ev["sp_e"] + shift_ne_m[1],
            ev["sp_d"],
            feedforward_ned_m_s=(ev["vff"], 0.0, 0.0),
        )
    if name.endswith("_stop_call"):
        return Setpoint.hold()
    if "vn" in ev and "dur" in ev:
        return Setpoint.velocity(ev["vn"], ev["ve"], ev["vd"])
    return previous  # e.g. E3c_frozen: the last setpoint keeps being re-sent


def _start_time(ev: dict[str, Any]) -> float:
    t = float(ev["t"])
    return t + HOLD_SWITCH_DELAY_S if ev["ev"].endswith("_stop_call") else t


def _rms(a: FloatArray, b: FloatArray) -> float:
    if len(a) == 0:
        return math.nan
    return float(np.sqrt(np.mean(np.sum((a[:, :2] - b[:, :2]) ** 2, axis=1))))


def _travel(
    setpoint: Setpoint, pos_ned_m: FloatArray, direction: FloatArray
) -> tuple[float, float]:
    """Furthest travel and final offset along ``direction`` past the reference point: the
    position setpoint if there is one, else where the segment started."""
    sp = setpoint.position_ned_m
    ref = np.array(sp[:2]) if sp is not None else pos_ned_m[0, :2]
    along = (pos_ned_m[:, :2] - ref) @ direction
    return float(np.max(along)), float(along[-1])


def replay_chain(
    recording: Recording,
    chain: Sequence[str],
    params: VehicleParams | None = None,
    physics_dt_s: float = 0.005,
) -> list[SegmentResult]:
    """Replay one chain of segments from the recorded state at its start.

    Returns one result per segment; a trailing end marker (``E4c_end``) only closes the
    previous segment's window.
    """
    events = [recording.event(name) for name in chain]
    t0 = float(events[0]["t"])
    pos0, vel0 = recording.estimate.at(t0)
    model = VehicleModel(
        params,
        initial_position_ned_m=(float(pos0[0]), float(pos0[1]), float(pos0[2])),
        initial_velocity_ned_m_s=(float(vel0[0]), float(vel0[1]), float(vel0[2])),
        physics_dt_s=physics_dt_s,
        t0_s=t0,
        armed=True,
    )
    results: list[SegmentResult] = []
    setpoint = Setpoint.velocity(0.0, 0.0, 0.0)
    north = np.array([1.0, 0.0])  # every stale/hold case flew north
    for k, ev in enumerate(events):
        name = str(ev["ev"])
        if name.endswith("_end"):
            break
        t_start = _start_time(ev)
        if k + 1 < len(events):
            t_end = _start_time(events[k + 1])
        else:
            t_end = recording.next_event_time(float(ev["t"]))
        if t_start > model.t_s:
            model.step(setpoint, t_start - model.t_s)  # up to the switch
        rec_p, _ = recording.estimate.at(t_start)
        shift = (model.state.position_ned_m[:2] - rec_p[:2]).tolist()
        setpoint = _setpoint_for(ev, setpoint, (shift[0], shift[1]))
        rec_setpoint = _setpoint_for(ev, setpoint, (0.0, 0.0))
        est = recording.estimate.window(t_start, t_end)
        tru = recording.truth.window(t_start, t_end)
        model_p = np.empty_like(est.position_ned_m)
        model_v = np.empty_like(est.velocity_ned_m_s)
        for j, t in enumerate(est.t_s):
            state = model.step(setpoint, max(float(t) - model.t_s, 0.0))
            model_p[j] = state.position_ned_m
            model_v[j] = state.velocity_ned_m_s
        model_v_at_truth = np.column_stack(
            [np.interp(tru.t_s, est.t_s, model_v[:, i]) for i in range(3)]
        )
        travel_m = travel_r = hold_m = hold_r = math.nan
        if name in TRAVEL_SEGMENTS:
            travel_m, hold_m = _travel(setpoint, model_p, north)
            travel_r, hold_r = _travel(rec_setpoint, est.position_ned_m, north)
        results.append(
            SegmentResult(
                name=name,
                duration_s=float(t_end - t_start),
                rms_estimate_m_s=_rms(model_v, est.velocity_ned_m_s),
                rms_truth_m_s=_rms(model_v_at_truth, tru.velocity_ned_m_s),
                travel_model_m=travel_m,
                travel_recorded_m=travel_r,
                hold_model_m=hold_m,
                hold_recorded_m=hold_r,
            )
        )
    return results


def replay_all(
    recording: Recording | None = None,
    params: VehicleParams | None = None,
    physics_dt_s: float = 0.005,
) -> list[SegmentResult]:
    """Replay every chain in :data:`CHAINS` with the model's sub-step ``physics_dt_s``
    (the simulator's 200 Hz by default; the mock autopilot steps at 100 Hz)."""
    rec = recording if recording is not None else load_recording()
    out: list[SegmentResult] = []
    for chain in CHAINS:
        out.extend(replay_chain(rec, chain, params, physics_dt_s))
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``coaa-bench vehicle``."""
    parser.add_argument("--json", action="store_true", help="print results as JSON")
    parser.add_argument(
        "--drag-per-s", type=float, default=None, help="override VehicleParams.drag_per_s"
    )


def _fmt(x: float, spec: str) -> str:
    return "-" if math.isnan(x) else format(x, spec)


def run(args: argparse.Namespace) -> int:
    """Run the replay and print per-segment model errors; returns the exit code."""
    params = VehicleParams()
    if getattr(args, "drag_per_s", None) is not None:
        params = VehicleParams(**{**asdict(params), "drag_per_s": args.drag_per_s})
    results = replay_all(params=params)
    steps = [r for r in results if r.name in STEP_SEGMENTS]
    summary = {
        "step_rms_estimate_mean_m_s": float(np.mean([r.rms_estimate_m_s for r in steps])),
        "step_rms_estimate_max_m_s": float(np.max([r.rms_estimate_m_s for r in steps])),
    }
    if getattr(args, "json", False):
        print(json.dumps({"params": asdict(params), "segments": [asdict(r) for r in results],
                          "summary": summary}, indent=2))  # fmt: skip
        return 0
    print(f"{'segment':<16}{'dur s':>7}{'rms est':>9}{'rms gt':>8}"
          f"{'travel':>9}{'rec':>7}{'hold':>8}{'rec':>7}")  # fmt: skip
    for r in results:
        print(
            f"{r.name:<16}{r.duration_s:>7.1f}{r.rms_estimate_m_s:>9.3f}{r.rms_truth_m_s:>8.3f}"
            f"{_fmt(r.travel_model_m, '9.2f'):>9}{_fmt(r.travel_recorded_m, '7.2f'):>7}"
            f"{_fmt(r.hold_model_m, '8.2f'):>8}{_fmt(r.hold_recorded_m, '7.2f'):>7}"
        )
    print(
        f"step segments: mean RMS {summary['step_rms_estimate_mean_m_s']:.3f} m/s, "
        f"max {summary['step_rms_estimate_max_m_s']:.3f} m/s (vs PX4 estimate)"
    )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry point (``python -m coaa_offboard.bench.vehicle_bench``)."""
    parser = argparse.ArgumentParser(prog="coaa-bench vehicle", description=__doc__)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
