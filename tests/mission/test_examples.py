"""Every example in missions/ loads, matches the committed JSON Schema, and fits its world."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import pytest

from coaa_offboard.mission import load_mission
from coaa_offboard.mission.schema import Mission, schema_text

MISSIONS = Path(__file__).resolve().parents[2] / "missions"
YAML_EXAMPLES = sorted(MISSIONS.glob("*.yaml"))
PLAN_EXAMPLES = sorted(MISSIONS.glob("*.plan"))


def test_examples_exist() -> None:
    names = {p.name for p in YAML_EXAMPLES}
    assert {
        "estate_inventory.yaml",
        "factory_floor.yaml",
        "factory_floor_second_run.yaml",
        "random_scattered.yaml",
        "random_blocks.yaml",
        "random_forest.yaml",
        "random_maze.yaml",
        "movingai_maze.yaml",
        "geodetic_estate.yaml",
        "geodetic_no_home.yaml",
    } <= names
    assert [p.name for p in PLAN_EXAMPLES] == ["estate_route.plan"]


def test_schema_json_is_up_to_date() -> None:
    committed = (MISSIONS / "schema.json").read_text(encoding="utf-8")
    assert committed == schema_text(), (
        "missions/schema.json is stale: run "
        "python -c 'from coaa_offboard.mission.schema import main; main()'"
    )
    assert json.loads(committed)["properties"]["version"]["const"] == 1


@pytest.mark.parametrize("path", YAML_EXAMPLES + PLAN_EXAMPLES, ids=lambda p: p.name)
def test_example_loads_and_round_trips(path: Path) -> None:
    mission = load_mission(path)
    assert mission.version == 1
    assert mission.name == path.stem
    assert len(mission.waypoints) >= 1
    # The dump validates again to the same mission (the schema is closed under its output).
    again = Mission.model_validate(mission.model_dump(mode="python"))
    assert again == mission


@pytest.mark.parametrize("path", YAML_EXAMPLES, ids=lambda p: p.name)
def test_example_keys_are_in_json_schema(path: Path) -> None:
    """A light JSON-Schema check without the jsonschema package: every top-level key of the
    file is a schema property and every required property is present."""
    import yaml

    schema = json.loads((MISSIONS / "schema.json").read_text(encoding="utf-8"))
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    assert set(data) <= set(schema["properties"])
    assert set(schema["required"]) <= set(data)
    assert schema["additionalProperties"] is False


def test_estate_inventory_has_two_stops_before_the_target() -> None:
    m = load_mission(MISSIONS / "estate_inventory.yaml")
    wps = m.resolved_waypoints()
    assert len(wps) == 3
    assert [w.hold_s for w in wps] == [3.0, 3.0, 0.0]
    assert [w.acceptance_radius_m for w in wps] == [1.5, 1.5, 1.0]
    assert wps[-1].name == "target"
    assert m.sim is not None and m.sim.world.spec() == {"type": "palm_estate", "seed": 3}


def test_second_run_prior_map_resolved_against_the_mission_file() -> None:
    m = load_mission(MISSIONS / "factory_floor_second_run.yaml")
    assert m.prior_map == (MISSIONS / "learned" / "factory_floor_map.yaml").resolve()
    first = load_mission(MISSIONS / "factory_floor.yaml")
    assert first.prior_map is None
    assert first.resolved_waypoints() == m.resolved_waypoints()


def test_geodetic_example_matches_the_estate_world_route() -> None:
    m = load_mission(MISSIONS / "geodetic_estate.yaml")
    got = [(w.north_m, w.east_m) for w in m.resolved_waypoints()]
    # The palm_estate seed-7 world's stops and goal relative to its start (7 decimal places
    # of a degree are ~1 cm).
    want = [(24.85, 76.25), (67.25, 22.05), (86.15, 93.5)]
    for (n, e), (wn, we) in zip(got, want, strict=True):
        assert n == pytest.approx(wn, abs=0.02) and e == pytest.approx(we, abs=0.02)
    assert m.sim_home.lat_deg == pytest.approx(47.397742)


def test_geodetic_example_without_home_flies_the_same_route_about_the_vehicle() -> None:
    """In simulation the vehicle's home is sim.home, so the route is geodetic_estate's."""
    m = load_mission(MISSIONS / "geodetic_no_home.yaml")
    with_home = load_mission(MISSIONS / "geodetic_estate.yaml")
    assert m.home is None
    assert m.resolved_waypoints(m.sim_home) == with_home.resolved_waypoints()
    assert m.geofence_ned(m.sim_home) == with_home.geofence_ned()


@pytest.mark.parametrize(
    "path", [p for p in YAML_EXAMPLES if "sim:" in p.read_text()], ids=lambda p: p.name
)
def test_example_route_is_flyable_in_its_world(path: Path) -> None:
    """Take-off is at the world's start (the NED origin): each leg must be reachable for a
    0.5 m vehicle in the ground truth, and every waypoint inside the world."""
    worlds = pytest.importorskip("coaa_offboard.sim.worlds")
    m = load_mission(path)
    assert m.sim is not None
    world = worlds.build_world(m.sim.world.spec(), base_dir=path.parent)
    s_n, s_e = world.start
    # The mock autopilot's home is sim_home (a geodetic mission is flown about it).
    route = m.resolved_waypoints(m.sim_home if m.frame == "geodetic" else None)
    points = [(s_n, s_e)] + [(s_n + w.north_m, s_e + w.east_m) for w in route]
    size_n, size_e = world.size_m
    for n, e in points:
        assert 0.0 < n < size_n and 0.0 < e < size_e
    for a, b in itertools.pairwise(points):
        assert world.reachable(a, b, 0.5), f"{path.name}: {a} -> {b} not reachable"
