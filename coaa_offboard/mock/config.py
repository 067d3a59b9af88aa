"""Configuration of the mock PX4 autopilot (frozen, validated once, built by the CLI)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from coaa_offboard.mock.estimator import EstimatorErrorModel
from coaa_offboard.mock.faults import Fault
from coaa_offboard.mock.geo import GeoPoint
from coaa_offboard.sim.vehicle import VehicleParams

# PX4 SITL's default home (Zurich), as in the recorded flights.
DEFAULT_HOME = GeoPoint(47.3977428, 8.5455967, 488.0)

# Stream rates [Hz] on every link; 0 disables. PX4's onboard-link rates are in
# PX4_FACTS.md; the mock sends fewer messages (and fewer kinds) to save CPU, see
# docs/mock_px4.md.
DEFAULT_STREAM_RATES_HZ: Mapping[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 5.0,
    "EXTENDED_SYS_STATE": 5.0,
    "GLOBAL_POSITION_INT": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "ATTITUDE": 50.0,
    "ATTITUDE_QUATERNION": 10.0,
    "POSITION_TARGET_LOCAL_NED": 10.0,
    "GPS_RAW_INT": 2.0,
    "BATTERY_STATUS": 0.5,
    "HOME_POSITION": 0.5,
    "PING": 1.0,
    # PX4: VFR_HUD 4 Hz on the GCS link, 10 on the onboard one; MISSION_CURRENT 1 Hz and
    # CURRENT_MODE 0.5 Hz on both (tests/data/px4_traces/gcs_protocol.jsonl).
    "VFR_HUD": 4.0,
    "MISSION_CURRENT": 1.0,
    "CURRENT_MODE": 0.5,
}


# The estimate error of PX4 SITL's EKF2 on SIH, as fitted (``coaa-fly --sim`` uses it).
PX4_SIH_ESTIMATOR_ERROR = EstimatorErrorModel()


@dataclass(frozen=True)
class LinkConfig:
    """One UDP link on 127.0.0.1.

    Parameters
    ----------
    remote_port
        Port the mock sends to (MAVSDK listens there with ``udpin://127.0.0.1:PORT``).
    local_port
        Port the mock sends from and receives on; 0 picks a free one.
    """

    remote_port: int
    local_port: int = 0

    def __post_init__(self) -> None:
        if not 1 <= self.remote_port <= 65535:
            raise ValueError(f"LinkConfig.remote_port must be 1-65535, got {self.remote_port}")
        if not 0 <= self.local_port <= 65535:
            raise ValueError(f"LinkConfig.local_port must be 0-65535, got {self.local_port}")


def _default_rates() -> dict[str, float]:
    return dict(DEFAULT_STREAM_RATES_HZ)


@dataclass(frozen=True)
class MockConfig:
    """Everything a :class:`~coaa_offboard.mock.autopilot.MockAutopilot` needs.

    Parameters
    ----------
    home
        Geodetic position of the ground point below the vehicle at boot: home, EKF and
        GPS origin, and NED origin of the ground truth.
    sysid, compid
        MAVLink ids of the autopilot (PX4: 1, 1).
    onboard
        The offboard-API link (PX4: from 14580 to 14540); None disables it.
    gcs
        The ground-station link (PX4: from 18570 to 14550); None disables it.
    ready_after_s
        Boot to "ready for takeoff" (pre-arm checks pass) [s]; PX4 SITL: about 4 s.
    physics_rate_hz
        Rate of the vehicle model and of the mode logic [Hz]. 100 Hz: the model's time
        constants are 0.1-0.2 s, and the replay of PX4 SITL's recorded flights meets every
        bound at 100 Hz as at the simulator's 200 Hz (``test_vehicle_conformance.py``).
    stream_rates_hz
        Rate of each periodic message by MAVLink name [Hz]; 0 disables a stream.
    params
        PX4 parameter values replacing the mock's defaults.
    vehicle_params
        Vehicle model parameters; None derives them from the MPC_* parameters.
    initial_position_ned_m
        Start position in the NED frame at ``home`` [m] (z = 0 on the ground).
    initial_yaw_deg
        Heading at boot [deg].
    faults
        Faults to inject, each at its time after start.
    seed
        Seed of all random draws (packet loss, estimate error).
    estimator_error
        Error of the position estimate the MAVLink messages carry and PX4's controller
        acts on (:class:`~coaa_offboard.mock.estimator.EstimatorErrorModel`, fitted to PX4
        SITL); None: the estimate is the truth. ``coaa-fly --sim`` turns it on
        (:data:`PX4_SIH_ESTIMATOR_ERROR`); tests that need the exact estimate leave it off.
    """

    home: GeoPoint = DEFAULT_HOME
    sysid: int = 1
    compid: int = 1
    onboard: LinkConfig | None = field(
        default_factory=lambda: LinkConfig(remote_port=14540, local_port=14580)
    )
    gcs: LinkConfig | None = field(
        default_factory=lambda: LinkConfig(remote_port=14550, local_port=18570)
    )
    ready_after_s: float = 4.0
    physics_rate_hz: float = 100.0
    stream_rates_hz: Mapping[str, float] = field(default_factory=_default_rates)
    params: Mapping[str, float] = field(default_factory=dict)
    vehicle_params: VehicleParams | None = None
    initial_position_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_yaw_deg: float = 0.0
    faults: tuple[Fault, ...] = ()
    seed: int = 0
    estimator_error: EstimatorErrorModel | None = None

    def __post_init__(self) -> None:
        if not 1 <= self.sysid <= 255:
            raise ValueError(f"MockConfig.sysid must be 1-255, got {self.sysid}")
        if not 1 <= self.compid <= 255:
            raise ValueError(f"MockConfig.compid must be 1-255, got {self.compid}")
        if not (self.ready_after_s >= 0.0 and math.isfinite(self.ready_after_s)):
            raise ValueError(f"MockConfig.ready_after_s must be >= 0, got {self.ready_after_s}")
        if not 10.0 <= self.physics_rate_hz <= 2000.0:
            raise ValueError(
                f"MockConfig.physics_rate_hz must be 10-2000, got {self.physics_rate_hz}"
            )
        for name, rate in self.stream_rates_hz.items():
            if name not in DEFAULT_STREAM_RATES_HZ:
                known = ", ".join(DEFAULT_STREAM_RATES_HZ)
                raise ValueError(f"MockConfig.stream_rates_hz: unknown stream {name!r} ({known})")
            if not (rate >= 0.0 and math.isfinite(rate)):
                raise ValueError(f"MockConfig.stream_rates_hz[{name!r}] must be >= 0, got {rate}")
        merged = dict(DEFAULT_STREAM_RATES_HZ)
        merged.update(self.stream_rates_hz)
        object.__setattr__(self, "stream_rates_hz", merged)
