"""Real-data import: defects repaired or dropped with a reason, landmarks vs occluders, map file v2,
bounded-memory free-space tests and district routes. Hand-made GeoJSON with known outcomes."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from world.camera import NONE_LABEL, CameraRenderer
from world.city_map import Building, CityMap, MapError
from world.config import WorldConfig
from world.default_map import default_city
from world.geojson_import import (
    DROP_DUPLICATE,
    DROP_NOT_POLYGON,
    DROP_SLIVER_AREA,
    DROP_SLIVER_WIDTH,
    choose_landmarks,
    import_geojson_with_report,
    landmark_coverage,
    route_m_per_run,
)
from world.map_file import city_from_document, city_to_document, load_map, save_map
from world.textures import occluder_appearance

LON0, LAT0 = 24.94, 60.17
M_PER_DEG_LAT = 111_412.0  # at 60 deg N (WGS84), to 0.1 %
M_PER_DEG_LON = 111_320.0 * math.cos(math.radians(LAT0))


def lonlat(points_m) -> list[list[float]]:
    """Ring of ENU-ish metres near (LON0, LAT0) as closed lon/lat list."""
    ring = [[LON0 + x / M_PER_DEG_LON, LAT0 + y / M_PER_DEG_LAT] for x, y in points_m]
    return [*ring, ring[0]]


def rect(x0, y0, x1, y1):
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def feature(rings, props=None, fid=None, multi=False):
    coords = [[lonlat(r) for r in poly] for poly in rings] if multi else [lonlat(r) for r in rings]
    out = {
        "type": "Feature",
        "properties": props or {},
        "geometry": {"type": "MultiPolygon" if multi else "Polygon", "coordinates": coords},
    }
    if fid is not None:
        out["id"] = fid
    return out


def write(tmp_path, features, name="city.geojson"):
    path = tmp_path / name
    path.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    return path


def defect_city(tmp_path):
    """Ten clean 20 m blocks on a 60 m grid plus one of each defect of real OSM data."""
    features = [
        feature(
            [rect(60 * i, 60 * j, 60 * i + 20, 60 * j + 20)],
            {"building": "yes"},
            f"way/{10 * i + j}",
        )
        for i in range(4)
        for j in range(3)
        if (i, j) not in ((1, 1), (2, 1))
    ]
    bowtie = [(60, 60), (80, 80), (80, 60), (60, 80)]  # self-intersecting ring
    features.append(feature([bowtie], {"name": "Bowtie Hall", "height": "15 m"}, "way/900"))
    features.append(feature([rect(120, 60, 120.1, 60.09)], {}, "way/901"))  # 0.009 m^2
    # 12 m^2, 0.3 m wide
    features.append(feature([[(120, 70), (160, 70), (160, 70.3), (120, 70.3)]], {}, "way/902"))
    # duplicate of way/0
    features.append(feature([rect(0, 0, 20, 20)], {"building": "yes"}, "way/903"))
    features.append(
        feature(
            [[rect(120, 100, 130, 110)], [rect(140, 100, 150, 110)]],
            {"name": "Twin Towers", "building:levels": "6"},
            "relation/904",
            multi=True,
        )
    )
    features.append(
        feature(
            [rect(240, 60, 270, 90), rect(250, 70, 260, 80)],
            {"name": "Courtyard House", "building": "apartments"},
            "way/905",
        )
    )  # one hole
    features.append(
        {
            "type": "Feature",
            "properties": {"name": "bus stop"},
            "geometry": {"type": "Point", "coordinates": [LON0, LAT0]},
        }
    )
    return write(tmp_path, features)


def test_real_data_defects_import_with_a_summary(tmp_path):
    city, report = import_geojson_with_report(defect_city(tmp_path), margin_m=25.0, clearance_m=6.0)
    assert report.n_features == 17
    assert report.n_repaired == 1  # the bow-tie, split in two triangles
    assert report.dropped == {
        DROP_SLIVER_AREA: 1,
        DROP_SLIVER_WIDTH: 1,
        DROP_DUPLICATE: 1,
        DROP_NOT_POLYGON: 1,
    }
    assert report.n_holes_filled == 1 and report.n_parts_split == 2  # bow-tie 2nd part + 2nd tower
    assert report.n_buildings == 10 + 2 + 2 + 1 == len(city.buildings)
    names = [b.name for b in city.buildings]
    assert (
        "Bowtie Hall" in names
        and "Bowtie Hall (part 2)" in names
        and "Twin Towers (part 2)" in names
    )
    by_name = {b.name: b for b in city.buildings}
    assert (
        by_name["Bowtie Hall"].height_m == 15.0 and by_name["Twin Towers (part 2)"].height_m == 18.0
    )
    # The courtyard is filled: a point in it is inside the building; the bow-tie parts are
    # triangles.
    origin = report.origin_lonlat
    yard = np.array([[255.0, 75.0]]) - _offset(origin)
    assert city.inside_building(yard)[0]
    assert len(by_name["Bowtie Hall"].footprint) == 3
    assert "buildings kept" in report.table() and "sliver" in report.table()
    assert city.metadata["import"]["dropped"][DROP_DUPLICATE] == 1


def _offset(origin_lonlat) -> np.ndarray:
    """ENU of (LON0, LAT0) relative to the import origin is minus this (metres)."""
    return np.array(
        [(origin_lonlat[0] - LON0) * M_PER_DEG_LON, (origin_lonlat[1] - LAT0) * M_PER_DEG_LAT]
    )


def test_landmarks_choose_named_tall_and_spread(tmp_path):
    features = [
        feature(
            [rect(40 * i, 40 * j, 40 * i + 15, 40 * j + 15)], {"building": "yes"}, f"way/{i}_{j}"
        )
        for i in range(6)
        for j in range(6)
    ]
    features[7]["properties"].update(name="Town Hall")
    features[28]["properties"].update(height="40")
    features[8]["properties"].update(name="Next To Town Hall")  # adjacent to 7: spread loses it
    city, _report = import_geojson_with_report(
        write(tmp_path, features), landmarks=4, clearance_m=6.0
    )
    assert city.n_landmarks == 4 and len(city.buildings) == 36
    assert "Town Hall" in city.landmark_names and "building_way/4_4" in city.landmark_names
    occluders = [b for b in city.buildings if city.building_landmark[b.id] < 0]
    assert len(occluders) == 32 and all(b.appearance.pattern == "grid" for b in occluders)
    assert {b.appearance.window_rgb for b in occluders} == {occluder_appearance("x").window_rgb}
    # Facade classes: landmark class on landmark facades, -1 elsewhere.
    for k, b in enumerate(city.landmark_buildings):
        assert np.all(city.facade_landmark[city.facade_building == b] == k)
    assert np.sum(city.facade_landmark < 0) == 32 * 4
    # Chosen by id/name instead:
    again, _ = import_geojson_with_report(
        write(tmp_path, features, "b.geojson"),
        landmark_ids=["way/0_0", "Town Hall"],
        clearance_m=6.0,
    )
    assert again.landmark_names == ["building_way/0_0", "Town Hall"]
    with pytest.raises(MapError, match="no kept building"):
        import_geojson_with_report(
            write(tmp_path, features, "c.geojson"), landmark_ids=["way/nope"]
        )


def test_choose_landmarks_prefers_score_then_spread():
    centroids = np.array([[0.0, 0.0], [1.0, 0.0], [100.0, 0.0], [100.0, 100.0]])
    scores = np.array([3.0, 2.9, 1.0, 0.5])
    ok = np.ones(4, bool)
    assert choose_landmarks(scores, centroids, 1, ok, ok) == [0]
    assert choose_landmarks(scores, centroids, 2, ok, ok) == [0, 2]  # 1 is next to 0
    assert choose_landmarks(scores, centroids, 4, ok, ok) == [0, 1, 2, 3]


def _two_building_city(landmark_ids):
    """A landmark (0) behind a non-landmark occluder (1) seen from the west."""
    app = occluder_appearance("a")
    near = Building(
        0, "near", np.array([[10.0, -5.0], [12.0, -5.0], [12.0, 5.0], [10.0, 5.0]]), 10.0, app
    )
    far = Building(
        1, "far", np.array([[20.0, -10.0], [25.0, -10.0], [25.0, 10.0], [20.0, 10.0]]), 20.0, app
    )
    return CityMap(
        "two",
        (near, far),
        (-10.0, -20.0, 40.0, 20.0),
        np.array([[0.0, 15.0], [0.0, -15.0]]),
        landmark_ids=landmark_ids,
    )


def test_ray_hitting_a_non_landmark_first_is_none_for_camera_and_filter():
    from agent.config import MeasurementConfig
    from agent.measurement_model import FacadeMeasurementModel

    city = _two_building_city((1,))  # only the far building is a landmark (class 0)
    assert city.n_landmarks == 1 and city.landmark_names == ["far"]
    camera = CameraRenderer(city, WorldConfig().camera)
    poses = np.array(
        [
            [0.0, 0.0, 0.0],  # occluder first -> none
            [0.0, 8.0, 0.0],  # passes north of the occluder -> far (class 0)
            [0.0, 0.0, math.pi],
        ]
    )  # looks away -> none
    assert camera.labels(poses).tolist() == [NONE_LABEL, 0, NONE_LABEL]
    model = FacadeMeasurementModel(city, MeasurementConfig(camera_range_m=40.0))
    building, free, _ = model.view(poses)
    assert building.tolist() == [-1, 0, -1] and free.all()
    # Same geometry, both landmarks: the occluder is class 0, the far building class 1.
    both = _two_building_city(None)
    assert CameraRenderer(both, WorldConfig().camera).labels(poses).tolist() == [0, 1, NONE_LABEL]
    probs = np.array([0.9, 0.1])  # "far" (class 0) likely, "none" unlikely
    log_like = model.log_likelihood(poses, probs)
    assert log_like[1] > log_like[0] and log_like[0] == log_like[2]


def test_map_file_v2_round_trip_and_v1_compatible(tmp_path):
    city = _two_building_city((1,))
    city = CityMap(
        city.name,
        city.buildings,
        city.bounds,
        city.route,
        landmark_ids=(1,),
        metadata={"import": {"n_features": 2}},
    )
    path = save_map(city, tmp_path / "two.json")
    doc = json.loads(path.read_text())
    assert (
        doc["version"] == 2
        and doc["landmarks"] == [1]
        and doc["metadata"]["import"]["n_features"] == 2
    )
    loaded = load_map(path)
    assert (
        loaded.landmark_ids == (1,)
        and loaded.map_id == city.map_id
        and loaded.metadata == city.metadata
    )
    # The landmark set is part of the map id (a model trained on other classes must not load).
    assert _two_building_city(None).map_id != city.map_id
    # All-landmark maps stay version 1 (old readers, unchanged ids): the default city's file.
    default_doc = city_to_document(default_city())
    assert default_doc["version"] == 1 and "landmarks" not in default_doc
    v1 = dict(default_doc)
    assert city_from_document(v1, "v1").map_id == default_city().map_id
    for bad, fragment in (
        ([5], "do not exist"),
        ([1, 1], "duplicate"),
        ([], "empty"),
        (["x"], "integers"),
    ):
        doc2 = dict(doc, landmarks=bad)
        with pytest.raises(MapError, match=fragment):
            city_from_document(doc2, "bad.json")
    with pytest.raises(MapError, match="unknown key"):
        city_from_document(dict(default_doc, landmarks=[0]), "v1-with-v2-key.json")


def test_inside_building_matches_brute_force_even_odd():
    """The STRtree and the chunked dense paths give the same answers as the dense (points x facades)
    even-odd rule."""
    rng = np.random.default_rng(3)
    city = default_city()
    points = rng.uniform(-10, 130, (5000, 2))
    a, b = city.facade_start, city.facade_end
    px, py = points[:, 0:1], points[:, 1:2]
    crosses = (a[:, 1] > py) != (b[:, 1] > py)
    dy = np.where(b[:, 1] == a[:, 1], 1e-300, b[:, 1] - a[:, 1])
    hit = crosses & (px < a[:, 0] + (py - a[:, 1]) * (b[:, 0] - a[:, 0]) / dy)
    offsets = np.flatnonzero(np.r_[True, np.diff(city.facade_building) != 0])
    brute = np.any(np.add.reduceat(hit.astype(np.int64), offsets, axis=1) % 2 == 1, axis=1)
    assert (
        np.array_equal(city.inside_building(points, chunk=777, method="tree"), brute)
        and brute.sum() > 300
    )
    assert np.array_equal(city.inside_building(points, method="dense"), brute)
    assert np.array_equal(city.inside_building(points), brute)
    with pytest.raises(ValueError, match="method"):
        city.inside_building(points, method="fast")


def test_district_route_of_a_big_map_stays_in_free_space(tmp_path):
    """A 2.4 km x 2.4 km grid town (1600 buildings): --area and --route-length-m routes stay in
    the district, in free space, >= clearance from every facade."""
    features = []
    for i in range(40):
        for j in range(40):
            x, y = 60.0 * i, 60.0 * j
            features.append(
                feature([rect(x, y, x + 30 + (i % 3) * 5, y + 30 + (j % 2) * 5)], {}, f"w{i}_{j}")
            )
    path = write(tmp_path, features)
    for options in ({"area": (-300.0, -300.0, 300.0, 300.0)}, {"route_length_m": 2400.0}):
        city, report = import_geojson_with_report(path, landmarks=8, clearance_m=6.0, **options)
        xmin, ymin, xmax, ymax = report.route_area_m
        assert xmax - xmin <= 600.0 + 1e-6 and ymax - ymin <= 600.0 + 1e-6
        route = city.route
        assert np.all(
            (route[:, 0] >= xmin)
            & (route[:, 0] <= xmax)
            & (route[:, 1] >= ymin)
            & (route[:, 1] <= ymax)
        )
        ends = np.roll(route, -1, axis=0)
        samples = np.concatenate(
            [p + np.linspace(0, 1, 100)[:, None] * (q - p) for p, q in zip(route, ends)]
        )
        assert city.is_free(samples).all()
        import shapely

        walls = shapely.MultiLineString(
            [np.vstack([b.footprint, b.footprint[:1]]) for b in city.buildings]
        )
        loop = shapely.LineString(np.vstack([route, route[:1]]))
        assert loop.distance(walls) >= 6.0 - 1e-6
        assert report.route_length_m > 300.0 and city.n_landmarks == 8


def test_landmark_coverage_of_a_square_route():
    """A 100 m square loop (400 m) and the camera's 40 m range: a landmark off one corner covers
    the 34.7 m of each side next to it (sqrt(40^2 - 5^2) - 5), a landmark far away nothing, one
    in the middle all of it."""
    route = np.array(rect(0.0, 0.0, 100.0, 100.0), float)
    corner = np.array(rect(-10.0, -10.0, -5.0, -5.0), float)
    far = np.array(rect(300.0, 300.0, 310.0, 310.0), float)
    middle = np.array(rect(25.0, 25.0, 75.0, 75.0), float)
    seen_m = 2.0 * (math.sqrt(40.0**2 - 5.0**2) - 5.0)
    n_near, gap_m = landmark_coverage([corner, far, middle], [0, 1], route)
    assert n_near == 1 and gap_m == pytest.approx(400.0 - seen_m, abs=4.0)
    assert landmark_coverage([corner, far, middle], [1], route) == (0, pytest.approx(400.0))
    assert landmark_coverage([corner, far, middle], [], route) == (0, pytest.approx(400.0))
    assert landmark_coverage([corner, far, middle], [1, 2], route) == (
        1,
        pytest.approx(0.0, abs=1e-9),
    )
    # the default formation drives at 0.8 m/s in half of each period, 0.5 s steps
    assert route_m_per_run(400) == pytest.approx(400 * 0.5 * 0.8 * 0.5)


def test_bad_input_files_give_one_clear_error(tmp_path):
    from world.geojson_import import import_geojson

    cases = {
        "notjson.geojson": ("{not json", "not valid JSON"),
        "list.geojson": ("[1, 2]", "FeatureCollection"),
        "empty.geojson": (
            json.dumps({"type": "FeatureCollection", "features": []}),
            "no usable building",
        ),
    }
    for name, (text, fragment) in cases.items():
        path = tmp_path / name
        path.write_text(text)
        with pytest.raises(MapError) as info:
            import_geojson(path)
        assert str(path) in str(info.value) and fragment in str(info.value)
    big = tmp_path / "big.geojson"
    with big.open("wb") as fh:  # sparse file: no disk used
        fh.truncate(400_000_000)
    with pytest.raises(MapError, match="too large for the memory budget"):
        import_geojson(big)


def test_cli_import_options_and_their_errors(tmp_path):
    from typer.testing import CliRunner

    from deploy.cli.app import app

    extract = "tests/fixtures/osm/helsinki_small.geojson"
    runner = CliRunner()
    out = tmp_path / "hs.json"
    ok = runner.invoke(
        app,
        [
            "map",
            "import",
            extract,
            "--out",
            str(out),
            "--landmarks",
            "2",
            "--area=-120,-180,160,220",
            "--clearance-m",
            "6",
        ],
    )
    assert ok.exit_code == 0, ok.output
    assert "route district [m]" in ok.output and load_map(out).n_landmarks == 2
    # both landmarks cover the route; one alone leaves more than a run's drive without any
    assert load_map(out).metadata["import"]["route_gap_m"] < route_m_per_run(400)
    assert "warning" not in ok.output
    one = runner.invoke(
        app,
        [
            *("map", "import", extract, "--out", str(out), "--landmark-ids", "Ateneum"),
            *("--area=-120,-180,160,220", "--clearance-m", "6"),
        ],
    )
    assert one.exit_code == 0 and load_map(out).metadata["import"]["route_gap_m"] > 300.0
    assert "warning: the route has 3" in one.output and "--route-length-m" in one.output
    for args, fragment in (
        (["--area", "1,2,3"], "expected xmin,ymin,xmax,ymax"),
        (["--landmarks", "2", "--landmark-ids", "x"], "not both"),
        (["--area=0,0,1,1", "--route-length-m", "500"], "not both"),
        (["--crop=5000,5000,6000,6000"], "no building has its centroid"),
        (["--route-length-m", "100000"], "--route-length-m 100000 asks for a district of side"),
    ):
        bad = runner.invoke(
            app, ["map", "import", extract, "--out", str(tmp_path / "x.json"), *args]
        )
        lines = [line for line in bad.output.splitlines() if line.strip()]
        assert bad.exit_code == 2 and len(lines) == 1 and fragment in lines[0], bad.output
