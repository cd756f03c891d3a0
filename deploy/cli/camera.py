"""`swarm camera`: render one camera view (or a contact sheet of all buildings) to PNG."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from deploy.cli.common import fail as _fail
from deploy.cli.common import load_map_or_default
from world.config import WorldConfig


def camera(
    out: Annotated[Path, typer.Option("--out", help="PNG file to write.")],
    pose: Annotated[
        tuple[float, float, float] | None,
        typer.Option("--pose", help="Camera pose X Y YAW [m, m, rad] (ENU, yaw CCW from east)."),
    ] = None,
    sheet: Annotated[
        bool, typer.Option("--sheet", help="Contact sheet of every building instead of one view.")
    ] = False,
    map_path: Annotated[
        Path | None,
        typer.Option("--map", help="Map file (.json or .geojson); default city if omitted."),
    ] = None,
    seed: Annotated[int, typer.Option("--seed", min=0, help="Seed of the sensor noise.")] = 0,
    scale: Annotated[
        int, typer.Option("--scale", min=1, max=32, help="Nearest-neighbour upscale factor.")
    ] = 4,
) -> None:
    """Render what a robot camera sees at --pose and print the label, or a --sheet of all
    buildings."""
    import cv2
    import numpy as np

    # lazy import: loads cv2 only when this command runs (swarm start-up time)
    from world.camera import NONE_LABEL, CameraRenderer

    if out.suffix.lower() != ".png":
        raise _fail(f"{out}: --out must be a .png file")
    if sheet == (pose is not None):
        raise _fail("give exactly one of --pose X Y YAW or --sheet")
    city = load_map_or_default(map_path)
    try:
        renderer = CameraRenderer(city, WorldConfig().camera)
        rng = np.random.default_rng(seed)
        if sheet:
            from deploy.runs.camera_sheet import contact_sheet

            image = contact_sheet(city, renderer, rng, scale=min(scale, 3))
            message = f"wrote {out}: contact sheet of {city.n_landmarks} buildings ({city.name})"
        else:
            pose_array = np.asarray(pose, dtype=float)
            if not np.all(np.isfinite(pose_array)):
                raise ValueError(
                    f"--pose must be finite numbers, got {' '.join(f'{v:g}' for v in pose)}"
                )
            if not city.in_bounds(pose_array[:2]):
                xmin, ymin, xmax, ymax = city.bounds
                raise ValueError(
                    f"--pose {pose[0]:g} {pose[1]:g} is outside the map {city.name!r} "
                    f"(x in [{xmin:g}, {xmax:g}] m, y in [{ymin:g}, {ymax:g}] m)"
                )
            label = renderer.label(pose_array)
            image = cv2.resize(
                renderer.render(pose_array, rng),
                None,
                fx=scale,
                fy=scale,
                interpolation=cv2.INTER_NEAREST,
            )
            name = "none" if label == NONE_LABEL else city.landmark_names[label]
            message = f"label {label} {name}\nwrote {out}"
    except ValueError as exc:  # MapError included: a pose the renderer refuses
        raise _fail(str(exc)) from None
    if not cv2.imwrite(str(out), image[..., ::-1]):
        raise _fail(f"{out}: cannot write")
    typer.echo(message)


def register(app: typer.Typer) -> None:
    """Add this module's commands to the top-level app."""
    app.command("camera")(camera)
