"""The project's exceptions, one small hierarchy.

::

    CoaaError
    ├── ConfigError            a file or option the user gave is wrong (exit code 2)
    │   └── MissionError       a mission file failed validation
    ├── SensorError            sensor data missing, stale or malformed
    │   └── PayloadError       a scan payload could not be decoded
    └── FlightError            the flight could not be carried out
        ├── ConnectionTimeout  no autopilot answered in time
        ├── PreflightError     health never became OK
        │   ├── HomeUnavailable    the vehicle reported no home in time
        │   └── HomeMismatch       the mission does not fit the vehicle's home
        ├── ArmingDenied       the vehicle refused to arm
        ├── OffboardRejected   the vehicle refused OFFBOARD
        ├── ModeTakenAway      the pilot (or a failsafe) switched mode during the flight
        └── LinkLost           the MAVLink link went silent

Expected outcomes of the algorithm ("no path") are values, not exceptions.
"""

from __future__ import annotations


class CoaaError(Exception):
    """Base of every error this project raises on purpose."""


class ConfigError(CoaaError):
    """A configuration or input file is invalid."""


class MissionError(ConfigError):
    """A mission file failed validation; the message names file, field and expectation."""


class SensorError(CoaaError):
    """Sensor data is missing, stale or malformed."""


class PayloadError(SensorError):
    """A sensor payload could not be decoded."""


class FlightError(CoaaError):
    """The flight could not be carried out."""


class ConnectionTimeout(FlightError):
    """No autopilot answered within the timeout."""


class PreflightError(FlightError):
    """Vehicle health did not become OK within the timeout."""


class HomeUnavailable(PreflightError):
    """The vehicle reported no home position within the timeout (a geodetic mission
    cannot be placed without it)."""


class HomeMismatch(PreflightError):
    """The vehicle's home does not fit the mission (far from the file's home, waypoints out
    of range, or outside the geofence): planned for another field."""


class ArmingDenied(FlightError):
    """The vehicle refused to arm."""


class OffboardRejected(FlightError):
    """The vehicle refused to switch to OFFBOARD."""


class ModeTakenAway(FlightError):
    """The flight mode was changed away from OFFBOARD by the pilot or a failsafe."""


class LinkLost(FlightError):
    """The MAVLink link went silent."""


class FenceBreached(FlightError):
    """The vehicle's position is outside the mission's fence."""
