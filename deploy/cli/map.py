"""`swarm map ...` commands: `show` (top-view PNG) and `import` (GeoJSON -> swarm-map JSON)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from deploy.cli.common import fail as _fail
from deploy.cli.common import load_map_or_default, need_file
from deploy.runs.map_plot import render_top_view
from world.city_map import MapError
from world.config import WorldConfig
from world.map_file import save_map

app = typer.Typer(no_args_is_help=True, rich_markup_mode=None)


@app.command("show")
def show(
    out: Annotated[Path, typer.Option("--out", help="PNG file to write.")],
    map_path: Annotated[
        Path | None,
        typer.Option("--map", help="Map file (.json or .geojson); default city if omitted."),
    ] = None,
    robots: Annotated[
        int, typer.Option("--robots", min=1, max=1000, help="Robots in the line formation.")
    ] = WorldConfig().n_robots,
    comm_range: Annotated[
        float, typer.Option("--comm-range", min=0.0, help="Radio range r [m].")
    ] = WorldConfig().comm_range_m,
    spacing: Annotated[
        float, typer.Option("--spacing", min=0.0, help="Formation spacing [m].")
    ] = WorldConfig().formation.spacing_m,
) -> None:
    """Draw a top view of the map: buildings, clutter, route, robots' start and comm range."""
    if out.suffix.lower() != ".png":
        raise _fail(f"{out}: --out must be a .png file")
    city = load_map_or_default(map_path)
    try:
        render_top_view(city, out, n_robots=robots, comm_range_m=comm_range, spacing_m=spacing)
    except MapError as exc:
        raise _fail(str(exc)) from None
    except OSError as exc:
        raise _fail(f"{out}: cannot write ({exc.strerror or exc})") from None
    typer.echo(
        f"wrote {out} ({city.name}, map_id {city.map_id}, {len(city.buildings)} buildings, "
        f"{city.n_landmarks} landmarks)"
    )


def _area(text: str | None, option: str = "--area") -> tuple[float, float, float, float] | None:
    if text is None:
        return None
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4:
        raise _fail(
            f"{option} {text!r}: expected xmin,ymin,xmax,ymax in metres (ENU), e.g. "
            f"-300,-300,300,300"
        )
    return values


@app.command("import")
def import_(
    geojson: Annotated[
        Path, typer.Argument(help="GeoJSON FeatureCollection of building footprints (lon/lat).")
    ],
    out: Annotated[Path, typer.Option("--out", help="swarm-map JSON file to write.")],
    origin_lon: Annotated[
        float | None,
        typer.Option(
            "--origin-lon", help="ENU origin longitude [deg]; default footprint centroid."
        ),
    ] = None,
    origin_lat: Annotated[
        float | None, typer.Option("--origin-lat", help="ENU origin latitude [deg].")
    ] = None,
    landmarks: Annotated[
        int | None,
        typer.Option(
            "--landmarks",
            min=1,
            help="Choose this many distinctive buildings as the classifier's classes (default: "
            "all if <= 30, else 30).",
        ),
    ] = None,
    landmark_ids: Annotated[
        str | None,
        typer.Option(
            "--landmark-ids",
            help="Comma-separated feature ids or names of the landmark buildings (instead of "
            "--landmarks).",
        ),
    ] = None,
    area: Annotated[
        str | None,
        typer.Option(
            "--area",
            help="Route district xmin,ymin,xmax,ymax [m, ENU]; landmarks are chosen in it.",
        ),
    ] = None,
    route_length_m: Annotated[
        float | None,
        typer.Option(
            "--route-length-m",
            min=1.0,
            help="Route around a square district of side L/4 at the map centre.",
        ),
    ] = None,
    clearance_m: Annotated[
        float,
        typer.Option("--clearance-m", min=0.5, help="Route clearance from every building [m]."),
    ] = 8.0,
    crop: Annotated[
        str | None,
        typer.Option(
            "--crop",
            help="Keep only buildings with their centroid in xmin,ymin,xmax,ymax [m, ENU].",
        ),
    ] = None,
) -> None:
    """Convert OpenStreetMap-style GeoJSON building footprints into a metric swarm-map file.

    Defects of real data are repaired or dropped with a reason; the summary table is printed and
    stored in the map file's metadata.
    """
    # lazy import: loads cv2, shapely only when this command runs (swarm start-up time)
    from deploy.config import RunConfig
    from world.geojson_import import import_geojson_with_report, route_m_per_run

    if (origin_lon is None) != (origin_lat is None):
        raise _fail("give both --origin-lon and --origin-lat, or neither")
    if landmarks is not None and landmark_ids is not None:
        raise _fail("give --landmarks or --landmark-ids, not both")
    if area is not None and route_length_m is not None:
        raise _fail("give --area or --route-length-m, not both")
    need_file(geojson, "GeoJSON file")
    origin = None if origin_lon is None else (origin_lon, origin_lat)
    ids = (
        None if landmark_ids is None else [v.strip() for v in landmark_ids.split(",") if v.strip()]
    )
    try:
        city, report = import_geojson_with_report(
            geojson,
            origin_lonlat=origin,
            landmarks=landmarks,
            landmark_ids=ids,
            area=_area(area),
            route_length_m=route_length_m,
            clearance_m=clearance_m,
            crop=_area(crop, "--crop"),
        )
        save_map(city, out)
    except MapError as exc:
        raise _fail(str(exc)) from None
    typer.echo(report.table())
    steps = RunConfig().steps
    per_run_m = route_m_per_run(steps)
    if report.route_gap_m > per_run_m:
        typer.echo(
            f"warning: the route has {report.route_gap_m:.0f} m with no landmark within the "
            f"camera's range, and a {steps}-step run drives ~{per_run_m:.0f} m of it: a robot that "
            "starts there passes none and cannot localize from a global start; choose a smaller "
            "district (--route-length-m, --area) or more --landmarks (docs/real-maps.md)",
            err=True,
        )
    typer.echo(
        f"imported {city.n_landmarks} landmarks and {len(city.buildings)} buildings from "
        f"{geojson} -> "
        f"{out}, route {len(city.route)} waypoints, map_id {city.map_id}"
    )
