"""GeoJSON import: geodesy against haversine, properties, errors, `swarm map import`."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from deploy.cli.app import app
from world.city_map import MapError, polygon_area
from world.geojson_import import import_geojson, import_geojson_with_report, lonlat_to_enu
from world.map_file import load_map

FIXTURE = Path(__file__).parent / "fixtures" / "florence_small.geojson"
EARTH_MEAN_RADIUS_M = 6371008.8


def haversine_m(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    lon1, lat1, lon2, lat2 = (np.radians(v) for v in (a[..., 0], a[..., 1], b[..., 0], b[..., 1]))
    h = (
        np.sin((lat2 - lat1) / 2) ** 2
        + np.cos(lat1) * np.cos(lat2) * np.sin((lon2 - lon1) / 2) ** 2
    )
    return 2 * EARTH_MEAN_RADIUS_M * np.arcsin(np.sqrt(h))


@pytest.fixture(scope="module")
def fixture_doc():
    return json.loads(FIXTURE.read_text())


@pytest.fixture(scope="module")
def imported():
    return import_geojson_with_report(FIXTURE)


def test_import_fixture_summary(imported):
    city, report = imported
    # The MultiPolygon "Loggia" is split into its two parts; the point feature is dropped.
    assert city.n_landmarks == 5 and city.landmark_ids is None
    assert city.landmark_names == [
        "Palazzo Prova",
        "church_way/1002",
        "Loggia",
        "Loggia (part 2)",
        "Torre",
    ]
    assert (report.n_skipped, report.n_holes_dropped, report.n_parts_split) == (1, 1, 1)
    heights = [b.height_m for b in city.buildings]
    assert heights == [21.0, 12.0, 10.0, 10.0, 30.0]  # "21 m", 4 levels, default x2, 30
    assert all(polygon_area(b.footprint) > 0 for b in city.buildings)  # CW church ring reversed
    assert (
        abs(report.origin_lonlat[0] - 11.2503) < 3e-4
        and abs(report.origin_lonlat[1] - 43.7703) < 3e-4
    )
    assert city.metadata["import"]["n_buildings"] == 5


def test_vertex_distances_match_haversine(imported, fixture_doc):
    city, _ = imported
    # Every pair of vertices of the polygons that were kept (single-ring Polygon features 0 and 3).
    for feature_index, building in ((0, city.buildings[0]), (3, city.buildings[4])):
        lonlat = np.array(fixture_doc["features"][feature_index]["geometry"]["coordinates"][0][:-1])
        enu = building.footprint
        i, j = np.triu_indices(len(lonlat), 1)
        # Footprint order may be reversed; match vertices by nearest ENU of the lon/lat.
        expected_enu = lonlat_to_enu(lonlat, imported[1].origin_lonlat)
        order = np.argmin(np.linalg.norm(expected_enu[:, None] - enu[None], axis=2), axis=1)
        d_enu = np.linalg.norm(enu[order][i] - enu[order][j], axis=1)
        d_hav = haversine_m(lonlat[i], lonlat[j])
        np.testing.assert_allclose(d_enu, d_hav, rtol=5e-3)
    # Across buildings too (the whole map is one frame).
    all_lonlat = np.array(
        [fixture_doc["features"][k]["geometry"]["coordinates"][0][0] for k in (0, 3)]
    )
    all_enu = lonlat_to_enu(all_lonlat, imported[1].origin_lonlat)
    np.testing.assert_allclose(
        np.linalg.norm(all_enu[0] - all_enu[1]),
        haversine_m(all_lonlat[0], all_lonlat[1]),
        rtol=5e-3,
    )


def test_enu_axes_and_scale_on_the_ellipsoid():
    origin = (11.25, 43.77)
    east, north = lonlat_to_enu(np.array([[11.26, 43.77], [11.25, 43.78]]), origin)
    assert east[0] > 0 and abs(east[1]) < 1.0 and north[1] > 0 and abs(north[0]) < 1e-6
    # Small steps scale by the meridian radius M and the prime-vertical radius N of WGS84.
    a, e2, lat = 6378137.0, 6.69437999014e-3, math.radians(43.77)
    w = 1.0 - e2 * math.sin(lat) ** 2
    meridian_m, prime_vertical_m = a * (1 - e2) / w**1.5, a / math.sqrt(w)
    step_rad = math.radians(0.01)
    assert abs(north[1] - meridian_m * step_rad) < 0.05  # 1111.07 m
    assert abs(east[0] - prime_vertical_m * math.cos(lat) * step_rad) < 0.05  # 805.15 m


def test_imported_map_is_usable_and_route_clear(imported, tmp_path):
    city, _ = imported
    route = city.route
    assert len(route) >= 3 and city.is_free(route).all()
    ends = np.roll(route, -1, axis=0)
    samples = np.concatenate(
        [a + np.linspace(0, 1, 200)[:, None] * (b - a) for a, b in zip(route, ends)]
    )
    d = samples[:, None, :] - city.facade_start[None]
    seg = city.facade_end - city.facade_start
    t = np.clip(np.einsum("nsk,sk->ns", d, seg) / np.sum(seg * seg, axis=1), 0, 1)
    dist = np.linalg.norm(d - t[..., None] * seg, axis=2)
    assert dist.min() >= 7.5
    # deterministic: same appearance and route twice; a saved file loads to the same map
    again = import_geojson(FIXTURE)
    assert again.map_id == city.map_id and np.array_equal(again.route, route)
    assert len({b.appearance for b in city.buildings}) == 4  # the two Loggia parts look alike
    assert load_map(FIXTURE).map_id == city.map_id


def test_given_origin_shifts_the_frame():
    shifted = import_geojson(FIXTURE, origin_lonlat=(11.25, 43.77))
    # Palazzo's south-west corner is exactly at the given origin.
    assert np.min(np.linalg.norm(shifted.buildings[0].footprint, axis=1)) < 1e-6


def _write(tmp_path, doc, name="bad.geojson"):
    path = tmp_path / name
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return path


@pytest.mark.parametrize(
    "label,mutate,fragment",
    [
        (
            "lat",
            lambda d: d["features"][0]["geometry"]["coordinates"][0][1].__setitem__(1, 95.0),
            "latitude 95",
        ),
        (
            "lon",
            lambda d: d["features"][0]["geometry"]["coordinates"][0][1].__setitem__(0, -200.0),
            "longitude -200",
        ),
        (
            "projected",
            lambda d: d["features"][0]["geometry"]["coordinates"][0][1].__setitem__(0, 1252345.6),
            "projected CRS",
        ),
        (
            "only_points",
            lambda d: d.__setitem__("features", [d["features"][4]]),
            "no usable building",
        ),
        ("not_fc", lambda d: d.__setitem__("type", "Feature"), "FeatureCollection"),
        (
            "only_bad_rings",
            lambda d: d.__setitem__(
                "features",
                [
                    {
                        "type": "Feature",
                        "properties": {},
                        "geometry": {"type": "Polygon", "coordinates": [[[1, 2], "x"]]},
                    }
                ],
            ),
            "malformed coordinates",
        ),
        (
            "only_two_vertices",
            lambda d: d.__setitem__(
                "features",
                [
                    {
                        "type": "Feature",
                        "properties": {},
                        "geometry": {
                            "type": "Polygon",
                            "coordinates": [[[11.25, 43.77], [11.2501, 43.77], [11.25, 43.77]]],
                        },
                    }
                ],
            ),
            "degenerate",
        ),
    ],
)
def test_bad_geojson_gives_map_error(tmp_path, fixture_doc, label, mutate, fragment):
    doc = copy.deepcopy(fixture_doc)
    mutate(doc)
    path = _write(tmp_path, doc)
    with pytest.raises(MapError) as info:
        import_geojson(path)
    assert str(path) in str(info.value) and fragment in str(info.value)


def test_bad_feature_among_good_ones_is_dropped_with_reason(tmp_path, fixture_doc):
    doc = copy.deepcopy(fixture_doc)
    doc["features"][0]["geometry"]["coordinates"] = [[[1, 2], "x"]]
    doc["features"][1]["properties"]["height"] = "tall"
    city, report = import_geojson_with_report(_write(tmp_path, doc))
    assert report.dropped["malformed coordinates"] == 1 and len(city.buildings) == 4
    assert report.notes["unreadable 'height' tag (used levels or default)"] == 1
    assert city.buildings[0].height_m == 12.0  # fell back to 4 levels x 3 m


def test_dense_city_without_free_space_fails_clearly(tmp_path):
    # Two buildings 3 m apart filling the map: no 8 m clearance anywhere once margin is small.
    def square(lon, lat, d):
        return [[lon, lat], [lon + d, lat], [lon + d, lat + d], [lon, lat + d], [lon, lat]]

    doc = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"name": "a"},
                "geometry": {"type": "Polygon", "coordinates": [square(11.25, 43.77, 0.0003)]},
            }
        ],
    }
    path = _write(tmp_path, doc)
    with pytest.raises(MapError, match="route planning failed"):
        import_geojson(path, margin_m=5.0)


runner = CliRunner()


def test_cli_import_and_show(tmp_path):
    out = tmp_path / "florence.json"
    result = runner.invoke(app, ["map", "import", str(FIXTURE), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "buildings kept" in result.output and "5 buildings" in result.output
    loaded = load_map(out)
    assert loaded.n_landmarks == 5 and loaded.metadata["import"]["n_features"] == 5
    png = tmp_path / "florence.png"
    result = runner.invoke(app, ["map", "show", "--map", str(out), "--out", str(png)])
    assert result.exit_code == 0 and png.stat().st_size > 10_000


def test_cli_import_bad_file_exits_2_with_one_line(tmp_path):
    bad = _write(tmp_path, {"type": "FeatureCollection", "features": []})
    result = runner.invoke(app, ["map", "import", str(bad), "--out", str(tmp_path / "o.json")])
    assert result.exit_code == 2
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and "bad.geojson" in lines[0] and "no usable building" in lines[0]
