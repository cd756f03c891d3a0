"""Default city, map file format, validation errors, `swarm map` CLI."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from deploy.cli.app import app
from world.city_map import MapError, polygon_area
from world.default_map import default_city
from world.map_file import city_to_document, load_map, save_map
from world.map_validation import validate_city
from world.route_planner import plan_route

SHIPPED = Path(__file__).resolve().parents[1] / "world" / "maps" / "default.json"


def point_segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, S) distance of N points to S segments a -> b."""
    d = b - a
    t = np.clip(
        np.einsum("nsk,sk->ns", points[:, None, :] - a[None], d) / np.sum(d * d, axis=1), 0, 1
    )
    closest = a[None] + t[..., None] * d[None]
    return np.linalg.norm(points[:, None, :] - closest, axis=2)


def densify_loop(route: np.ndarray, step_m: float = 0.25) -> np.ndarray:
    ends = np.roll(route, -1, axis=0)
    pieces = [
        a + np.linspace(0, 1, int(np.ceil(np.hypot(*(b - a)) / step_m)) + 1)[:, None] * (b - a)
        for a, b in zip(route, ends)
    ]
    return np.concatenate(pieces)


def route_clearance_m(city, route=None) -> float:
    route = city.route if route is None else route
    return float(
        point_segment_distance(densify_loop(route), city.facade_start, city.facade_end).min()
    )


# ---- default city ------------------------------------------------------------------------------
def test_default_city_has_17_landmarks_of_gazebo_size(city):
    assert city.n_landmarks == 17
    assert [b.id for b in city.buildings] == list(range(17))
    assert len(set(city.landmark_names)) == 17
    for b in city.buildings:
        extent = np.ptp(b.footprint, axis=0)
        assert np.all((extent >= 6.0) & (extent <= 30.0)), b.name
        assert 4.0 <= b.height_m <= 25.0
        assert polygon_area(b.footprint) > 0  # counter-clockwise
    assert {len(b.footprint) for b in city.buildings} > {4}  # some non-rectangles
    validate_city(city)


def test_default_city_appearances_distinct_but_some_alike(city):
    looks = [b.appearance for b in city.buildings]
    assert len(set(looks)) == 17
    base = np.array([a.base_rgb for a in looks], dtype=float)
    dist = np.linalg.norm(base[:, None] - base[None], axis=2) + np.eye(17) * 1e9
    names = city.landmark_names
    for pair in [
        ("red_office", "brick_house"),
        ("blue_tower", "navy_police"),
        ("cream_villa", "beige_library"),
    ]:
        i, j = names.index(pair[0]), names.index(pair[1])
        assert dist[i, j] < 60  # same colour family
        assert (looks[i].window_spacing_m, looks[i].floor_height_m) != (
            looks[j].window_spacing_m,
            looks[j].floor_height_m,
        )
    assert np.sum(dist < 60) // 2 <= 4  # only the deliberate pairs are close
    assert len({a.pattern for a in looks}) == 4


def test_facade_normals_point_outward(city):
    mid = 0.5 * (city.facade_start + city.facade_end)
    eps = 0.05
    assert not city.inside_building(mid + eps * city.facade_normal).any()
    inside = city.inside_building(mid - eps * city.facade_normal)
    assert inside.all()
    np.testing.assert_allclose(np.linalg.norm(city.facade_normal, axis=1), 1.0)


def test_buildings_do_not_overlap(city):
    for b in city.buildings:
        others = [o for o in city.buildings if o.id != b.id]
        sub = type(city)(name="x", buildings=tuple(others), bounds=city.bounds, route=city.route)
        assert not sub.inside_building(b.footprint).any(), b.name
    # Vertex-free overlaps are impossible here: footprints are >= 2 m apart.
    gaps = point_segment_distance(
        np.concatenate([b.footprint for b in city.buildings]), city.facade_start, city.facade_end
    )
    owner = np.concatenate([np.full(len(b.footprint), b.id) for b in city.buildings])
    other = owner[:, None] != city.facade_building[None, :]
    assert gaps[other].min() >= 2.0


def test_route_is_a_closed_loop_with_clearance(city):
    route = city.route
    assert route.shape[1] == 2 and len(route) >= 8
    assert city.in_bounds(densify_loop(route)).all()
    assert route_clearance_m(city) >= 8.0  # 5 robots x 2 m line + margin
    # passes near every building (within camera range) along the way
    near = (
        point_segment_distance(densify_loop(route, 1.0), city.facade_start, city.facade_end) < 15.0
    )
    assert set(city.facade_building[near.any(axis=0)]) == set(range(17))


def test_clutter_on_sidewalks_not_on_route(city):
    kinds = {c.kind for c in city.clutter}
    assert kinds == {"tree", "car"}
    centers = np.array([c.center for c in city.clutter])
    radius = np.array([c.radius_m for c in city.clutter])
    to_route = point_segment_distance(centers, city.route, np.roll(city.route, -1, axis=0)).min(
        axis=1
    )
    assert np.all(to_route - radius >= 5.0)  # formation half-width 4 m + margin
    assert not city.inside_building(centers).any()
    to_building = point_segment_distance(centers, city.facade_start, city.facade_end).min(axis=1)
    trees = np.array([c.kind == "tree" for c in city.clutter])
    assert np.all(to_building[trees] > radius[trees])
    assert np.all(to_building[~trees] > 1.0)  # car half-width
    for c in city.clutter:
        if c.kind == "tree":
            assert 1.0 <= c.radius_m <= 2.0 and 4.0 <= c.height_m <= 6.0
        else:
            assert 1.5 <= c.radius_m <= 2.5 and c.height_m == 1.5


def test_default_city_is_deterministic(city):
    assert default_city().map_id == city.map_id


def test_shipped_file_equals_default_city(city):
    shipped = load_map(SHIPPED)
    assert shipped.map_id == city.map_id
    np.testing.assert_array_equal(shipped.route, city.route)
    assert city_to_document(shipped) == city_to_document(city)


def test_route_planner_finds_a_clear_loop_in_the_default_city(city):
    route = plan_route([b.footprint for b in city.buildings], city.bounds, clearance_m=8.0)
    assert route_clearance_m(city, route) >= 7.5  # grid resolution 0.5 m
    assert city.in_bounds(densify_loop(route)).all()
    near = (
        point_segment_distance(densify_loop(route, 1.0), city.facade_start, city.facade_end) < 15.0
    )
    assert len(set(city.facade_building[near.any(axis=0)])) >= 12


# ---- map file ------------------------------------------------------------------------------
def test_round_trip(tmp_path, city):
    path = save_map(city, tmp_path / "m.json")
    loaded = load_map(path)
    assert loaded.map_id == city.map_id
    assert city_to_document(loaded) == city_to_document(city)
    for a, b in zip(loaded.buildings, city.buildings):
        np.testing.assert_array_equal(a.footprint, b.footprint)
        assert a.appearance == b.appearance


def test_clockwise_footprint_is_reoriented(tmp_path, city):
    doc = city_to_document(city)
    doc["buildings"][3]["footprint"] = doc["buildings"][3]["footprint"][::-1]
    doc["buildings"][4]["footprint"].append(doc["buildings"][4]["footprint"][0])  # closed ring
    path = tmp_path / "cw.json"
    path.write_text(json.dumps(doc))
    loaded = load_map(path)
    assert polygon_area(loaded.buildings[3].footprint) > 0
    assert len(loaded.buildings[4].footprint) == 4
    assert (
        abs(polygon_area(loaded.buildings[3].footprint) - polygon_area(city.buildings[3].footprint))
        < 1e-9
    )


def _mutations():
    """(label, mutate(doc) -> doc or raw text, expected message fragment)."""

    def b(k, key, value):
        def f(doc):
            doc["buildings"][k][key] = value
            return doc

        return f

    def top(key, value):
        def f(doc):
            doc[key] = value
            return doc

        return f

    def app(key, value):
        def f(doc):
            doc["buildings"][0]["appearance"][key] = value
            return doc

        return f

    return [
        ("format", top("format", "other-map"), "unknown map format"),
        ("version", top("version", 7), "version"),
        ("empty", top("buildings", []), "no buildings"),
        ("two_vertices", b(0, "footprint", [[10, 10], [19, 10]]), "at least 3"),
        (
            "bowtie",
            b(0, "footprint", [[10, 10], [19, 23], [19, 10], [10, 23]]),
            "self-intersecting",
        ),
        ("zero_area", b(0, "footprint", [[10, 10], [15, 10], [19, 10]]), "area"),
        ("nan", lambda d: json.dumps(d).replace("[10.0, 10.0]", "[NaN, 10.0]", 1), "non-finite"),
        ("huge", b(0, "footprint", [[10, 10], [2e6, 10], [10, 23]]), "beyond"),
        ("string_coord", b(0, "footprint", [[10, "a"], [19, 10], [10, 23]]), "[x, y]"),
        ("duplicate_id", b(1, "id", 0), "duplicate building ids"),
        ("id_gap", b(16, "id", 20), "0..16"),
        ("height_zero", b(0, "height_m", 0), "height_m"),
        ("height_neg", b(0, "height_m", -3.0), "height_m"),
        ("height_str", b(0, "height_m", "tall"), "height_m"),
        ("pattern", app("pattern", "zigzag"), "unknown appearance pattern"),
        ("colour", app("base_rgb", [300, 0, 0]), "colour"),
        (
            "route_in_building",
            top("route", [[15.0, 15.0], [120.0, 0.0], [0.0, 120.0]]),
            "inside a building",
        ),
        ("route_out", top("route", [[0.0, 0.0], [500.0, 0.0], [0.0, 120.0]]), "outside bounds"),
        (
            "route_through",
            top("route", [[0.0, 0.0], [40.0, 40.0], [0.0, 40.0]]),
            "passes through a building",
        ),
        ("unknown_key", b(0, "colour", "red"), "unknown key"),
        ("bounds", top("bounds", [0, 0, -1, 5]), "xmin < xmax"),
        ("not_json", lambda d: "{ this is not json", "not valid JSON"),
        ("list_top", lambda d: "[1, 2, 3]", "JSON object"),
    ]


@pytest.mark.parametrize("label,mutate,fragment", _mutations(), ids=[m[0] for m in _mutations()])
def test_bad_map_files_raise_one_clear_error(tmp_path, city, label, mutate, fragment):
    doc = mutate(copy.deepcopy(city_to_document(city)))
    path = tmp_path / f"bad_{label}.json"
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    with pytest.raises(MapError) as info:
        load_map(path)
    message = str(info.value)
    assert str(path) in message
    assert fragment in message
    assert "\n" not in message


def test_bad_extension_and_missing_file(tmp_path):
    with pytest.raises(MapError, match="extension"):
        load_map(tmp_path / "map.yaml")
    with pytest.raises(MapError, match="not found"):
        load_map(tmp_path / "nope.json")


# ---- CLI ---------------------------------------------------------------------------------------
runner = CliRunner()


def test_cli_show_default_and_file(tmp_path):
    out = tmp_path / "city.png"
    result = runner.invoke(
        app, ["map", "show", "--out", str(out), "--robots", "5", "--comm-range", "6"]
    )
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out2 = tmp_path / "shipped.png"
    result = runner.invoke(app, ["map", "show", "--map", str(SHIPPED), "--out", str(out2)])
    assert result.exit_code == 0, result.output
    assert out2.stat().st_size > 10_000


def test_cli_show_bad_file_one_line_exit_2(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "swarm-map", "version": 1')
    result = runner.invoke(
        app, ["map", "show", "--map", str(bad), "--out", str(tmp_path / "x.png")]
    )
    assert result.exit_code == 2
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and "bad.json" in lines[0] and "not valid JSON" in lines[0]
    assert not (tmp_path / "x.png").exists()
