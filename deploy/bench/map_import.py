"""Benchmark: `swarm map import` of a 10,000-building, 5 km x 5 km OpenStreetMap-like GeoJSON.

Writes a synthetic city (a 100 x 100 grid of 50 m plots; footprints are rotated rectangles and
L-shapes with 4-8 vertices, 2.5 % bow-tie rings, 1 % slivers, 1 % duplicates, 2 % two-part
MultiPolygons, 3 % courtyards, names / height / building:levels tags like real OSM), then runs
`swarm map import` on it in a child process and prints one JSON line per run: wall time [s]
and the child's peak RSS [MB] (`resource.getrusage(RUSAGE_CHILDREN).ru_maxrss`, one child per
measurement so the maximum is that run's). The same run also imports the small real fixture
(tests/fixtures/osm/helsinki_centre.geojson) as a reference on this shared machine.

    python -m deploy.bench.map_import [--buildings 10000] [--size-m 5000] [--repeats 1]

Targets (issue 10): <= 60 s and <= 2 GB peak RSS for 10,000 buildings over 5 km x 5 km.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

LON0, LAT0 = 24.94, 60.17
REFERENCE = (
    Path(__file__).resolve().parents[2] / "tests" / "fixtures" / "osm" / "helsinki_centre.geojson"
)


def synthetic_osm(n_buildings: int, size_m: float, seed: int = 0) -> dict:
    """A FeatureCollection of `n_buildings` footprints with the defects of real OSM exports."""
    rng = np.random.default_rng(seed)
    per_side = int(math.ceil(math.sqrt(n_buildings)))
    plot_m = size_m / per_side
    m_per_lon = 111_320.0 * math.cos(math.radians(LAT0))
    m_per_lat = 111_412.0

    def to_lonlat(xy: np.ndarray) -> list:
        ring = np.column_stack([LON0 + xy[:, 0] / m_per_lon, LAT0 + xy[:, 1] / m_per_lat])
        return np.round(np.vstack([ring, ring[:1]]), 7).tolist()

    features = []
    for k in range(n_buildings):
        i, j = divmod(k, per_side)
        centre = np.array([(i + 0.5) * plot_m, (j + 0.5) * plot_m])
        half = rng.uniform(0.2, 0.3, 2) * plot_m
        if rng.uniform() < 0.4:  # L-shape, 6 vertices
            cut = rng.uniform(0.3, 0.7, 2)
            local = (
                np.array(
                    [
                        [-1, -1],
                        [1, -1],
                        [1, -1 + 2 * cut[1]],
                        [-1 + 2 * cut[0], -1 + 2 * cut[1]],
                        [-1 + 2 * cut[0], 1],
                        [-1, 1],
                    ],
                    dtype=float,
                )
                * half
            )
        else:  # rectangle with mid-edge vertices
            local = (
                np.array([[-1, -1], [0, -1], [1, -1], [1, 1], [0, 1], [-1, 1]], dtype=float) * half
            )
        angle = rng.uniform(-0.2, 0.2)
        rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
        ring = local @ rot.T + centre
        props: dict = {"building": "yes"}
        u = rng.uniform()
        if u < 0.03:
            props["name"] = f"Building {k}"
        if rng.uniform() < 0.3:
            props["building:levels"] = str(int(rng.integers(1, 9)))
        elif rng.uniform() < 0.1:
            props["height"] = f"{rng.uniform(4, 40):.1f} m"
        geometry: dict = {"type": "Polygon", "coordinates": [to_lonlat(ring)]}
        d = rng.uniform()
        if d < 0.025:  # bow-tie: swap two vertices
            ring[[1, 2]] = ring[[2, 1]]
            geometry = {"type": "Polygon", "coordinates": [to_lonlat(ring)]}
        elif d < 0.045:  # two-part MultiPolygon
            shrink = 0.45
            left = (ring - centre) * shrink + centre - np.array([half[0] * 0.5, 0])
            right = (ring - centre) * shrink + centre + np.array([half[0] * 0.5, 0])
            geometry = {
                "type": "MultiPolygon",
                "coordinates": [[to_lonlat(left)], [to_lonlat(right)]],
            }
        elif d < 0.075:  # courtyard
            hole = (ring - centre) * 0.3 + centre
            geometry = {"type": "Polygon", "coordinates": [to_lonlat(ring), to_lonlat(hole[::-1])]}
        features.append(
            {"type": "Feature", "id": f"way/{k}", "properties": props, "geometry": geometry}
        )
        if d > 0.99:  # duplicate of this building
            features.append(
                {
                    "type": "Feature",
                    "id": f"way/{k}d",
                    "properties": dict(props),
                    "geometry": geometry,
                }
            )
        elif 0.98 < d <= 0.99:  # sliver next to it
            sliver = np.array([[0, 0], [3, 0], [3, 0.05], [0, 0.05]]) + ring[0] - np.array([0, 1.0])
            features.append(
                {
                    "type": "Feature",
                    "id": f"way/{k}s",
                    "properties": {"building": "yes"},
                    "geometry": {"type": "Polygon", "coordinates": [to_lonlat(sliver)]},
                }
            )
    return {"type": "FeatureCollection", "features": features}


def run_import(geojson: Path, out: Path) -> dict:
    """One `swarm map import` in a child process: wall time [s], peak RSS [MB], summary lines."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "deploy", "map", "import", str(geojson), "--out", str(out)],
        capture_output=True,
        text=True,
    )
    wall_s = time.perf_counter() - start
    peak_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    if done.returncode != 0:
        raise SystemExit(f"import of {geojson} failed: {done.stdout}{done.stderr}")
    return {
        "file": geojson.name,
        "wall_s": round(wall_s, 2),
        # ru_maxrss of children is the max over all children so far: valid when it grew.
        "peak_rss_mb": round(peak_kb / 1024.0, 1) if peak_kb > before else None,
        "summary": done.stdout.strip().splitlines()[-1],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--buildings", type=int, default=10_000)
    parser.add_argument("--size-m", type=float, default=5000.0)
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        big = Path(tmp) / f"synthetic_{args.buildings}.geojson"
        start = time.perf_counter()
        big.write_text(json.dumps(synthetic_osm(args.buildings, args.size_m)))
        print(
            json.dumps(
                {
                    "generated": big.name,
                    "mb": round(big.stat().st_size / 1e6, 1),
                    "gen_s": round(time.perf_counter() - start, 1),
                }
            ),
            flush=True,
        )
        # The reference goes first: a child's ru_maxrss only shows when it exceeds earlier children.
        if REFERENCE.is_file():
            print(
                json.dumps({"reference": True, **run_import(REFERENCE, Path(tmp) / "ref.json")}),
                flush=True,
            )
        for repeat in range(args.repeats):
            result = run_import(big, Path(tmp) / "big.json")
            result.update(
                buildings=args.buildings,
                size_m=args.size_m,
                repeat=repeat,
                target_wall_s=60.0,
                target_peak_rss_mb=2048.0,
            )
            print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
