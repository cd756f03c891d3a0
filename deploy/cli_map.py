"""`swarm map ...` commands: `show` (top-view PNG) and `import` (GeoJSON -> swarm-map JSON)."""
from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from deploy.cli_common import fail as _fail
from deploy.cli_common import load_map_or_default, need_file
from world.city_map import MapError
from world.config import WorldConfig

app = typer.Typer(no_args_is_help=True, rich_markup_mode=None)


@app.command("show")
def show(
    out: Annotated[Path, typer.Option("--out", help="PNG file to write.")],
    map_path: Annotated[Optional[Path], typer.Option("--map", help="Map file (.json or .geojson); default city if omitted.")] = None,
    robots: Annotated[int, typer.Option("--robots", min=1, max=1000, help="Robots in the line formation.")] = WorldConfig().n_robots,
    comm_range: Annotated[float, typer.Option("--comm-range", min=0.0, help="Radio range r [m].")] = WorldConfig().comm_range_m,
    spacing: Annotated[float, typer.Option("--spacing", min=0.0, help="Formation spacing [m].")] = WorldConfig().formation.spacing_m,
) -> None:
    """Draw a top view of the map: buildings, clutter, route, robots' start and comm range."""
    from deploy.map_plot import render_top_view
    if out.suffix.lower() != ".png":
        raise _fail(f"{out}: --out must be a .png file")
    city = load_map_or_default(map_path)
    try:
        render_top_view(city, out, n_robots=robots, comm_range_m=comm_range, spacing_m=spacing)
    except MapError as exc:
        raise _fail(str(exc)) from None
    except OSError as exc:
        raise _fail(f"{out}: cannot write ({exc.strerror or exc})") from None
    typer.echo(f"wrote {out} ({city.name}, map_id {city.map_id}, {city.n_landmarks} buildings)")


@app.command("import")
def import_(
    geojson: Annotated[Path, typer.Argument(help="GeoJSON FeatureCollection of building footprints (lon/lat).")],
    out: Annotated[Path, typer.Option("--out", help="swarm-map JSON file to write.")],
    origin_lon: Annotated[Optional[float], typer.Option("--origin-lon", help="ENU origin longitude [deg]; default footprint centroid.")] = None,
    origin_lat: Annotated[Optional[float], typer.Option("--origin-lat", help="ENU origin latitude [deg].")] = None,
) -> None:
    """Convert OpenStreetMap-style GeoJSON building footprints into a metric swarm-map file."""
    from world.geojson_import import import_geojson_with_report
    from world.map_file import save_map
    if (origin_lon is None) != (origin_lat is None):
        raise _fail("give both --origin-lon and --origin-lat, or neither")
    need_file(geojson, "GeoJSON file")
    origin = None if origin_lon is None else (origin_lon, origin_lat)
    try:
        city, report = import_geojson_with_report(geojson, origin_lonlat=origin)
        save_map(city, out)
    except MapError as exc:
        raise _fail(str(exc)) from None
    xmin, ymin, xmax, ymax = city.bounds
    typer.echo(f"imported {city.n_landmarks} buildings from {geojson} -> {out}: "
               f"{xmax - xmin:.0f} m x {ymax - ymin:.0f} m, route {len(city.route)} waypoints, "
               f"origin lon/lat {report.origin_lonlat[0]:.6f},{report.origin_lonlat[1]:.6f}, "
               f"skipped {report.n_skipped} non-polygon features, dropped {report.n_holes_dropped} holes "
               f"and {report.n_parts_dropped} extra parts, map_id {city.map_id}")
