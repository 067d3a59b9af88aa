"""The mission's fence as PX4's geofence: defence in depth behind the planner's fence.

The planner keeps the vehicle inside the mission's fence (its edges are walls); the same
fence is also uploaded to PX4 before arming, so that PX4 stops the vehicle by itself (its
``GF_ACTION``) if the app fails to. PX4 keeps an uploaded geofence across flights and
reboots (dataman), so a mission without a fence clears it: a fence left by an earlier
flight would otherwise stop this one wherever it crossed that old fence.

:class:`GeofenceUpload` is the fence in PX4's terms (geodetic: latitude/longitude [deg],
circle radii [m]), built from the mission's local NED shapes and the vehicle's home by
:func:`geofence_from_ned` (plain sequences of ``(north_m, east_m)`` vertices and
``(north_m, east_m, radius_m)`` circles) or :func:`geofence_from_fence` (any object with
the four shape tuples of ``coaa_offboard.core.fence.Fence``). :func:`sync_geofence` uploads
it through MAVSDK's geofence plugin (PX4's mission protocol, mission type FENCE), downloads
it again and compares, or clears the vehicle's geofence when the mission has none.

What PX4 does with it (measured on PX4 SITL 02e73e3b6f, tests/data/px4_traces/README.md):
every 0.2 s the navigator tests the estimated position against **every** shape (inside
every inclusion, outside every exclusion); on a breach, with ``GF_ACTION`` 2, the commander
switches to HOLD 0.4-0.7 m past the edge at 2.65 m/s, the vehicle brakes to 3.0-3.3 m past
it and flies back to where the breach was flagged.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from coaa_offboard.errors import MissionError, PreflightError
from coaa_offboard.mission.geo import geodetic_to_ned, ned_to_geodetic
from coaa_offboard.mission.schema import VehicleHome

MAX_FENCE_ITEMS = 64
"""PX4's geofence capacity in mission items (dataman ``DM_KEY_FENCE_POINTS_MAX``): one per
polygon vertex, one per circle."""

READBACK_TOLERANCE_DEG = 2e-7
"""How far a downloaded vertex may be from the uploaded one [deg]: the mission protocol
carries latitude/longitude as int32 1e-7 deg, so a round trip moves a point by at most
0.5e-7 deg (about 6 mm)."""

READBACK_RADIUS_TOLERANCE_M = 1e-3
"""How far a downloaded circle radius may be from the uploaded one [m] (a float32)."""

Vertex = tuple[float, float]
"""(latitude_deg, longitude_deg) in a :class:`GeoPolygon`, (north_m, east_m) in NED input."""


@dataclass(frozen=True)
class GeoPolygon:
    """A simple polygon, vertices (latitude_deg, longitude_deg) [deg], implicitly closed."""

    vertices_deg: tuple[Vertex, ...]

    def __post_init__(self) -> None:
        if len(self.vertices_deg) < 3:
            raise MissionError(
                f"a geofence polygon needs at least 3 vertices, got {len(self.vertices_deg)}"
            )
        for lat, lon in self.vertices_deg:
            _check_lat_lon(lat, lon, "geofence polygon vertex")


@dataclass(frozen=True)
class GeoCircle:
    """A circle: centre (latitude_deg, longitude_deg) [deg] and radius [m]."""

    center_deg: Vertex
    radius_m: float

    def __post_init__(self) -> None:
        _check_lat_lon(*self.center_deg, "geofence circle centre")
        if not (math.isfinite(self.radius_m) and self.radius_m > 0.0):
            raise MissionError(
                f"a geofence circle needs a positive radius [m], got {self.radius_m}"
            )


def _check_lat_lon(lat: float, lon: float, what: str) -> None:
    if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180):
        raise MissionError(f"{what} must be a finite latitude/longitude, got ({lat}, {lon})")


@dataclass(frozen=True)
class GeofenceUpload:
    """A geofence as PX4 stores it: inclusion and exclusion polygons and circles.

    PX4 allows a position inside every inclusion shape and outside every exclusion shape;
    an empty fence allows everywhere (and :func:`sync_geofence` clears the vehicle's).
    """

    inclusion_polygons: tuple[GeoPolygon, ...] = ()
    exclusion_polygons: tuple[GeoPolygon, ...] = ()
    inclusion_circles: tuple[GeoCircle, ...] = ()
    exclusion_circles: tuple[GeoCircle, ...] = ()

    def __post_init__(self) -> None:
        if self.item_count > MAX_FENCE_ITEMS:
            raise MissionError(
                f"the geofence needs {self.item_count} items (one per polygon vertex and per "
                f"circle); PX4 stores at most {MAX_FENCE_ITEMS}: simplify the fence polygons"
            )

    @property
    def empty(self) -> bool:
        """No shape at all."""
        return self.item_count == 0

    @property
    def item_count(self) -> int:
        """Mission items the upload takes (one per vertex, one per circle)."""
        vertices = sum(len(p.vertices_deg) for p in self.polygons)
        return vertices + len(self.inclusion_circles) + len(self.exclusion_circles)

    @property
    def polygons(self) -> tuple[GeoPolygon, ...]:
        return self.inclusion_polygons + self.exclusion_polygons

    def summary(self) -> str:
        """One line for logs: the shapes and items."""
        return (
            f"{len(self.inclusion_polygons)} inclusion / {len(self.exclusion_polygons)} "
            f"exclusion polygon(s), {len(self.inclusion_circles)} inclusion / "
            f"{len(self.exclusion_circles)} exclusion circle(s), {self.item_count} items"
        )


def _to_geodetic(north_m: float, east_m: float, home: VehicleHome) -> Vertex:
    """A local NED point as latitude/longitude: its offset from home, projected about home
    (the inverse of how missions convert geodetic points, ``mission.geo``)."""
    if not (math.isfinite(north_m) and math.isfinite(east_m)):
        raise MissionError(f"fence coordinates must be finite, got ({north_m}, {east_m})")
    return ned_to_geodetic(north_m - home.north_m, east_m - home.east_m, home.lat_deg, home.lon_deg)


def to_local_ned(lat_deg: float, lon_deg: float, home: VehicleHome) -> tuple[float, float]:
    """Latitude/longitude as a local NED point (north_m, east_m) [m] about ``home``."""
    n, e = geodetic_to_ned(lat_deg, lon_deg, home.lat_deg, home.lon_deg)
    return n + home.north_m, e + home.east_m


def geofence_from_ned(
    home: VehicleHome,
    inclusion_polygons: Sequence[Sequence[tuple[float, float]]] = (),
    exclusion_polygons: Sequence[Sequence[tuple[float, float]]] = (),
    inclusion_circles: Sequence[tuple[float, float, float]] = (),
    exclusion_circles: Sequence[tuple[float, float, float]] = (),
) -> GeofenceUpload:
    """The geofence for local NED shapes about the vehicle's ``home``.

    Parameters
    ----------
    home
        The vehicle's home (its latitude/longitude and where it is in the local frame).
    inclusion_polygons, exclusion_polygons
        Polygons, each a sequence of ``(north_m, east_m)`` vertices [m], local NED.
    inclusion_circles, exclusion_circles
        Circles, each ``(north_m, east_m, radius_m)`` [m], local NED.

    Raises
    ------
    MissionError
        A polygon with fewer than 3 vertices, a non-finite coordinate, a radius <= 0, or
        more items than PX4 stores (:data:`MAX_FENCE_ITEMS`).
    """

    def polygon(vertices: Sequence[tuple[float, float]]) -> GeoPolygon:
        return GeoPolygon(tuple(_to_geodetic(float(n), float(e), home) for n, e in vertices))

    def circle(c: tuple[float, float, float]) -> GeoCircle:
        n, e, r = c
        return GeoCircle(_to_geodetic(float(n), float(e), home), float(r))

    return GeofenceUpload(
        inclusion_polygons=tuple(polygon(p) for p in inclusion_polygons),
        exclusion_polygons=tuple(polygon(p) for p in exclusion_polygons),
        inclusion_circles=tuple(circle(c) for c in inclusion_circles),
        exclusion_circles=tuple(circle(c) for c in exclusion_circles),
    )


def geofence_from_fence(fence: Any, home: VehicleHome) -> GeofenceUpload:
    """The geofence for a planner fence: any object with ``inclusion_polygons``,
    ``exclusion_polygons`` (items with ``vertices_ne_m``), ``inclusion_circles`` and
    ``exclusion_circles`` (items with ``center_ne_m`` and ``radius_m``), as
    ``coaa_offboard.core.fence.Fence`` has; None gives the empty geofence."""
    if fence is None:
        return GeofenceUpload()

    def polygons(name: str) -> list[Sequence[tuple[float, float]]]:
        return [p.vertices_ne_m for p in getattr(fence, name, ())]

    def circles(name: str) -> list[tuple[float, float, float]]:
        return [(*c.center_ne_m, c.radius_m) for c in getattr(fence, name, ())]

    return geofence_from_ned(
        home,
        polygons("inclusion_polygons"),
        polygons("exclusion_polygons"),
        circles("inclusion_circles"),
        circles("exclusion_circles"),
    )


# -- MAVSDK ------------------------------------------------------------------------------


class GeofencePlugin(Protocol):
    """What :func:`sync_geofence` uses of ``mavsdk.asyncio.plugins.geofence.GeofenceAsync``."""

    async def upload_geofence(self, geofence_data: Any) -> Any: ...

    async def download_geofence(self) -> Any: ...

    async def clear_geofence(self) -> Any: ...


@dataclass(frozen=True)
class GeofenceSync:
    """What :func:`sync_geofence` did.

    ``action`` is "uploaded" or "cleared"; ``verified`` says the vehicle's geofence was
    downloaded and matched (False with ``detail`` when the download failed and only the
    upload's ACK vouches for it).
    """

    action: str
    items: int
    verified: bool
    detail: str = ""


def to_mavsdk(fence: GeofenceUpload) -> Any:
    """The fence as MAVSDK's ``GeofenceData``."""
    from mavsdk.plugins.geofence import Circle, FenceType, GeofenceData, Point, Polygon

    def polygon(p: GeoPolygon, kind: Any) -> Any:
        return Polygon([Point(lat, lon) for lat, lon in p.vertices_deg], kind)

    def circle(c: GeoCircle, kind: Any) -> Any:
        return Circle(Point(*c.center_deg), c.radius_m, kind)

    inc, exc = FenceType.INCLUSION, FenceType.EXCLUSION
    return GeofenceData(
        polygons=[polygon(p, inc) for p in fence.inclusion_polygons]
        + [polygon(p, exc) for p in fence.exclusion_polygons],
        circles=[circle(c, inc) for c in fence.inclusion_circles]
        + [circle(c, exc) for c in fence.exclusion_circles],
    )


def from_mavsdk(data: Any) -> GeofenceUpload:
    """MAVSDK's ``GeofenceData`` (a download) as a :class:`GeofenceUpload`."""

    def inclusion(shape: Any) -> bool:
        return int(shape.fence_type) == 0  # FenceType.INCLUSION

    def polygon(p: Any) -> GeoPolygon:
        return GeoPolygon(tuple((pt.latitude_deg, pt.longitude_deg) for pt in p.points))

    def circle(c: Any) -> GeoCircle:
        return GeoCircle((c.point.latitude_deg, c.point.longitude_deg), float(c.radius))

    return GeofenceUpload(
        inclusion_polygons=tuple(polygon(p) for p in data.polygons if inclusion(p)),
        exclusion_polygons=tuple(polygon(p) for p in data.polygons if not inclusion(p)),
        inclusion_circles=tuple(circle(c) for c in data.circles if inclusion(c)),
        exclusion_circles=tuple(circle(c) for c in data.circles if not inclusion(c)),
    )


def differences(sent: GeofenceUpload, got: GeofenceUpload) -> list[str]:
    """How a downloaded geofence differs from the uploaded one (empty: the same, within
    the protocol's 1e-7 deg resolution)."""
    problems: list[str] = []
    for name in ("inclusion_polygons", "exclusion_polygons"):
        a, b = getattr(sent, name), getattr(got, name)
        if len(a) != len(b):
            problems.append(f"{len(b)} {name.replace('_', ' ')} instead of {len(a)}")
            continue
        for i, (pa, pb) in enumerate(zip(a, b, strict=True)):
            if len(pa.vertices_deg) != len(pb.vertices_deg):
                problems.append(
                    f"{name}[{i}] has {len(pb.vertices_deg)} vertices instead of "
                    f"{len(pa.vertices_deg)}"
                )
                continue
            for j, (va, vb) in enumerate(zip(pa.vertices_deg, pb.vertices_deg, strict=True)):
                if max(abs(va[0] - vb[0]), abs(va[1] - vb[1])) > READBACK_TOLERANCE_DEG:
                    problems.append(f"{name}[{i}] vertex {j} is {vb} instead of {va}")
    for name in ("inclusion_circles", "exclusion_circles"):
        a, b = getattr(sent, name), getattr(got, name)
        if len(a) != len(b):
            problems.append(f"{len(b)} {name.replace('_', ' ')} instead of {len(a)}")
            continue
        for i, (ca, cb) in enumerate(zip(a, b, strict=True)):
            off = max(
                abs(ca.center_deg[0] - cb.center_deg[0]), abs(ca.center_deg[1] - cb.center_deg[1])
            )
            if (
                off > READBACK_TOLERANCE_DEG
                or abs(ca.radius_m - cb.radius_m) > READBACK_RADIUS_TOLERANCE_M
            ):
                problems.append(
                    f"{name}[{i}] is {cb.center_deg} r {cb.radius_m:.3f} m instead of "
                    f"{ca.center_deg} r {ca.radius_m:.3f} m"
                )
    return problems


async def sync_geofence(
    plugin: GeofencePlugin, fence: GeofenceUpload, timeout_s: float = 10.0
) -> GeofenceSync:
    """Make the vehicle's geofence ``fence``: upload and read back, or clear when empty.

    Parameters
    ----------
    plugin
        MAVSDK's ``GeofenceAsync`` for the vehicle.
    fence
        The mission's geofence (:class:`GeofenceUpload`); empty clears the vehicle's.
    timeout_s
        For the whole exchange [s].

    Raises
    ------
    PreflightError
        The vehicle refused the upload or the clear, did not answer within ``timeout_s``,
        or returned a different geofence: nothing must be armed on a fence PX4 does not
        hold.
    """
    from mavsdk.plugins.geofence import GeofenceError

    action = "cleared" if fence.empty else "uploaded"
    try:
        async with asyncio.timeout(timeout_s):
            if fence.empty:
                await plugin.clear_geofence()
            else:
                await plugin.upload_geofence(to_mavsdk(fence))
    except GeofenceError as exc:
        verb = "clearing" if fence.empty else f"uploading ({fence.summary()})"
        raise PreflightError(
            f"the vehicle refused {verb} the geofence: {exc.result.name}"
        ) from None
    except TimeoutError:
        raise PreflightError(
            f"the geofence was not {action} within {timeout_s:.0f} s (no answer from the "
            "vehicle's mission protocol)"
        ) from None
    try:
        async with asyncio.timeout(timeout_s):
            got = from_mavsdk(await plugin.download_geofence())
    except (GeofenceError, TimeoutError, MissionError) as exc:
        why = exc.result.name if isinstance(exc, GeofenceError) else str(exc) or "timeout"
        return GeofenceSync(action, fence.item_count, False, f"read-back failed: {why}")
    problems = differences(fence, got)
    if problems:
        raise PreflightError(
            f"the geofence the vehicle holds after it was {action} is not the mission's: "
            + "; ".join(problems[:4])
            + (f" (and {len(problems) - 4} more)" if len(problems) > 4 else "")
        )
    return GeofenceSync(action, fence.item_count, True)
