"""Top view of a CityMap (matplotlib, Agg): buildings, clutter, route, robots' start and comm
range."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from world.city_map import CityMap


def line_formation_start(route: np.ndarray, n_robots: int, spacing_m: float) -> np.ndarray:
    """(n, 2) start positions: a line centred on route[0], perpendicular to the first leg."""
    route = np.asarray(route, dtype=float)
    heading = route[1] - route[0]
    heading = heading / np.hypot(*heading)
    left = np.array([-heading[1], heading[0]])
    offsets_m = (np.arange(n_robots) - (n_robots - 1) / 2.0) * spacing_m
    return route[0] + offsets_m[:, None] * left


def render_top_view(
    city: CityMap,
    out_path: str | Path,
    *,
    n_robots: int,
    comm_range_m: float,
    spacing_m: float = 2.0,
    dpi: int = 150,
) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon, Rectangle

    xmin, ymin, xmax, ymax = city.bounds
    span_m = max(xmax - xmin, ymax - ymin)
    fig, ax = plt.subplots(figsize=(10, 10 * (ymax - ymin) / (xmax - xmin) + 0.6))
    ax.add_patch(
        Rectangle((xmin, ymin), xmax - xmin, ymax - ymin, fill=False, ls="--", ec="0.5", lw=1)
    )
    font = max(5.0, min(8.0, 900.0 / span_m))
    for b in city.buildings:
        rgb = np.asarray(b.appearance.base_rgb) / 255.0
        ax.add_patch(Polygon(b.footprint, closed=True, fc=rgb, ec="black", lw=0.8))
        cx, cy = np.mean(b.footprint, axis=0)
        if city.building_landmark[b.id] < 0:  # non-landmark occluder: no label
            continue
        ax.text(
            cx,
            cy,
            f"{city.building_landmark[b.id]}\n" + b.name.replace("_", "\n"),
            ha="center",
            va="center",
            fontsize=font,
            zorder=5,
            bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.65),
        )
    for c in city.clutter:
        if c.kind == "tree":
            ax.add_patch(
                Circle(c.center, c.radius_m, fc=np.asarray(c.rgb) / 255.0, ec="darkgreen", lw=0.4)
            )
        else:
            half_w = 0.9
            corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * [c.radius_m, half_w]
            rot = np.array(
                [[np.cos(c.yaw_rad), -np.sin(c.yaw_rad)], [np.sin(c.yaw_rad), np.cos(c.yaw_rad)]]
            )
            ax.add_patch(
                Polygon(
                    corners @ rot.T + c.center, fc=np.asarray(c.rgb) / 255.0, ec="black", lw=0.4
                )
            )
    loop = np.vstack([city.route, city.route[:1]])
    ax.plot(loop[:, 0], loop[:, 1], "-", color="tab:blue", lw=1.5, label="route (closed loop)")
    first_leg = city.route[1] - city.route[0]
    arrow_tip = city.route[0] + first_leg * min(1.0, 0.08 * span_m / np.hypot(*first_leg))
    ax.annotate(
        "",
        xy=arrow_tip,
        xytext=city.route[0],
        arrowprops=dict(arrowstyle="->", color="tab:blue", lw=2),
    )
    robots = line_formation_start(city.route, n_robots, spacing_m)
    for p in robots:
        ax.add_patch(Circle(p, comm_range_m, fill=False, ec="tab:red", lw=0.6, alpha=0.6))
    ax.plot(
        robots[:, 0],
        robots[:, 1],
        "o",
        color="tab:red",
        ms=4,
        label=f"{n_robots} robots (comm range {comm_range_m:g} m)",
    )
    ax.set_xlim(xmin - 0.03 * span_m, xmax + 0.03 * span_m)
    ax.set_ylim(ymin - 0.03 * span_m, ymax + 0.03 * span_m)
    ax.set_aspect("equal")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_title(f"{city.name}  (map_id {city.map_id}, {city.n_landmarks} landmarks)")
    ax.legend(loc="upper right", fontsize=8, framealpha=0.9)
    ax.grid(True, lw=0.3, alpha=0.5)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return out_path
