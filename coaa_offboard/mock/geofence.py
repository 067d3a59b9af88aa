"""PX4's geofence check on the fence items a ground station uploaded, as the mock runs it.

The shapes are read from the stored FENCE list (``mission_protocol.MissionManager``) the way
PX4's ``Geofence::updateFence`` reads dataman: a polygon is ``param1`` consecutive vertex
items of one kind, a circle one item with its radius in ``param1``. The test is PX4's
``Geofence::isInsidePolygonOrCircle``: the position must pass **every** shape (inside each
inclusion, outside each exclusion); polygons by PNPOLY on latitude/longitude as PX4 runs it
(``insidePolygon``), circles by the distance on PX4's local projection (``insideCircle``).
``GF_MAX_HOR_DIST`` / ``GF_MAX_VER_DIST`` (0: off) limit the distance from home.

:class:`GeofenceMonitor` is the navigator's ``geofence_breach_check`` plus the commander's
failsafe for it, as measured on PX4 SITL 02e73e3b6f (tests/data/px4_traces/
geofence_breach.jsonl): the check runs every 0.2 s (``GEOFENCE_CHECK_INTERVAL_US``) unless
``GF_ACTION`` is 0; a breach (the flag rising) says "Geofence: approaching or outside
geofence" and takes ``GF_ACTION``:

- 1 Warning: the text only;
- 2 Hold: "Failsafe activated", HOLD at the position where the breach was flagged (the
  navigator's reposition: the vehicle brakes past it and flies back);
- 3 Return, 5 Land: "Failsafe activated: entering Hold for N seconds" (``COM_FAIL_ACT_T``),
  HOLD, then RTL / LAND with "Failsafe activated" (immediately when the delay is 0);
- 4 Terminate: "Failsafe activated" and the motors stop (not flown on SITL).

The user's intended mode stays what it was (OFFBOARD, after disarming too). A mode change
by the user clears the failsafe (PX4's ``OnModeChangeOrDisarm``; Terminate never clears),
and while the vehicle stays outside it is not triggered again: only a new breach after
being inside does. ``GF_PREDICT`` (experimental in PX4, measured to fly the vehicle towards
the fence) is not modelled: the mock checks the position itself.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from coaa_offboard.mock.geo import GeoPoint, geodetic_to_ned
from coaa_offboard.mock.mission_protocol import StoredItem

CHECK_INTERVAL_S = 0.2
"""PX4's ``GEOFENCE_CHECK_INTERVAL_US`` [s]."""

BREACH_TEXT = "Geofence: approaching or outside geofence"
MAX_DIST_TEXT = "Geofence: exceeding maximum distance to Home"
MAX_ALT_TEXT = "Geofence: exceeding maximum altitude above Home"

_POLY_IN = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
_POLY_EX = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
_CIRCLE_IN = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
_CIRCLE_EX = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION


class GfAction(enum.IntEnum):
    """``GF_ACTION`` values."""

    NONE = 0
    WARN = 1
    HOLD = 2
    RETURN = 3
    TERMINATE = 4
    LAND = 5


@dataclass(frozen=True)
class FenceShape:
    """One stored shape: ``command`` (the vertex or circle command), ``inclusion``, the
    vertices (latitude_deg, longitude_deg) [deg] (one for a circle) and the radius [m]."""

    command: int
    vertices_deg: tuple[tuple[float, float], ...]
    radius_m: float = 0.0

    @property
    def inclusion(self) -> bool:
        return self.command in (_POLY_IN, _CIRCLE_IN)

    @property
    def circle(self) -> bool:
        return self.command in (_CIRCLE_IN, _CIRCLE_EX)


def fence_shapes(items: Sequence[StoredItem]) -> list[FenceShape]:
    """The shapes of a stored fence list, as PX4's ``updateFence`` walks it: a vertex item
    starts a polygon of ``params[0]`` vertices; an incomplete polygon or a run of mixed
    kinds is dropped (PX4 rejects such lists at upload, so this guards the mock only)."""
    shapes: list[FenceShape] = []
    i = 0
    while i < len(items):
        it = items[i]
        if it.command in (_POLY_IN, _POLY_EX):
            count = int(it.params[0])
            run = items[i : i + count]
            if count >= 3 and len(run) == count and all(r.command == it.command for r in run):
                shapes.append(FenceShape(it.command, tuple((r.x, r.y) for r in run)))
            i += max(count, 1)
        elif it.command in (_CIRCLE_IN, _CIRCLE_EX):
            shapes.append(FenceShape(it.command, ((it.x, it.y),), float(it.params[0])))
            i += 1
        else:
            i += 1
    return shapes


def _inside_polygon(vertices: Sequence[tuple[float, float]], lat: float, lon: float) -> bool:
    """PNPOLY on (lat, lon) exactly as PX4's ``Geofence::insidePolygon`` runs it."""
    c = False
    j = len(vertices) - 1
    for i in range(len(vertices)):
        lat_i, lon_i = vertices[i]
        lat_j, lon_j = vertices[j]
        if (lon_i >= lon) != (lon_j >= lon) and (
            lat <= (lat_j - lat_i) * (lon - lon_i) / (lon_j - lon_i) + lat_i
        ):
            c = not c
        j = i
    return c


def _inside_circle(shape: FenceShape, lat: float, lon: float) -> bool:
    """Strictly inside the circle, the distance measured on a local projection (PX4 projects
    both points about a reference near the vehicle; at fence scales that is this)."""
    clat, clon = shape.vertices_deg[0]
    n, e, _ = geodetic_to_ned(GeoPoint(clat, clon, 0.0), GeoPoint(lat, lon, 0.0))
    return n * n + e * e < shape.radius_m * shape.radius_m


def inside_fence(shapes: Sequence[FenceShape], lat_deg: float, lon_deg: float) -> bool:
    """PX4's ``isInsidePolygonOrCircle``: True with no shape; else every shape must pass."""
    for shape in shapes:
        inside = (
            _inside_circle(shape, lat_deg, lon_deg)
            if shape.circle
            else _inside_polygon(shape.vertices_deg, lat_deg, lon_deg)
        )
        if inside != shape.inclusion:
            return False
    return True


@dataclass(frozen=True)
class Breach:
    """What one check found (the three flags of PX4's ``geofence_result``)."""

    custom_fence: bool = False
    max_distance: bool = False
    max_altitude: bool = False

    @property
    def any(self) -> bool:
        return self.custom_fence or self.max_distance or self.max_altitude

    def texts(self) -> list[str]:
        """The commander's STATUSTEXTs for it, in PX4's order."""
        out = []
        if self.max_distance:
            out.append(MAX_DIST_TEXT)
        if self.max_altitude:
            out.append(MAX_ALT_TEXT)
        if self.custom_fence:
            out.append(BREACH_TEXT)
        return out


def check_position(
    shapes: Sequence[FenceShape],
    position: GeoPoint,
    home: GeoPoint | None,
    max_hor_dist_m: float,
    max_ver_dist_m: float,
) -> Breach:
    """One geofence check of a position [deg, m AMSL] against the fence and the limits."""
    too_far = too_high = False
    if home is not None and max_hor_dist_m > 0.0:
        n, e, _ = geodetic_to_ned(home, position)
        too_far = math.hypot(n, e) >= max_hor_dist_m
    if home is not None and max_ver_dist_m > 0.0:
        too_high = position.alt_m - home.alt_m >= max_ver_dist_m
    return Breach(
        custom_fence=not inside_fence(shapes, position.lat_deg, position.lon_deg),
        max_distance=too_far,
        max_altitude=too_high,
    )


class GeofenceMonitor:
    """The breach flag and the state of the failsafe it started.

    ``step`` returns the action to take now (None most of the time); the commander
    carries it out (its modes and texts live there).
    """

    def __init__(self) -> None:
        self.breach = Breach()
        self._last_check_s = -math.inf
        self.active: GfAction | None = None
        """The failsafe action under way (cleared by a user mode change or disarm)."""
        self.delayed: tuple[GfAction, float] | None = None
        """RTL or LAND due at this time [s], in HOLD until then (``COM_FAIL_ACT_T``)."""
        self.hold_point_ned_m: tuple[float, float, float] | None = None

    def due(self, now_s: float) -> bool:
        return now_s - self._last_check_s >= CHECK_INTERVAL_S - 1e-9

    def skip(self, now_s: float) -> None:
        """A check time passed without a check (``GF_ACTION`` 0); the flag stays."""
        self._last_check_s = now_s

    def check(self, now_s: float, breach: Breach) -> bool:
        """Record a check's result; True when the flag rose (a new breach)."""
        self._last_check_s = now_s
        rose = breach.any and not self.breach.any
        self.breach = breach
        return rose

    def pop_delayed(self, now_s: float) -> GfAction | None:
        """The delayed action once its time has come."""
        if self.delayed is None or now_s < self.delayed[1] - 1e-9:
            return None
        action = self.delayed[0]
        self.delayed = None
        return action

    def clear(self) -> None:
        """A user mode change or a disarm: the failsafe ends (Terminate never does)."""
        if self.active is not GfAction.TERMINATE:
            self.active = None
            self.delayed = None
            self.hold_point_ned_m = None
