"""Contact sheet of camera views: every building from several automatic viewpoints, titled."""

from __future__ import annotations

import cv2
import numpy as np

from world.camera import NONE_LABEL, CameraRenderer
from world.city_map import CityMap
from world.geometry import ray_segment_hits, unit_directions

VIEW_DISTANCES_M = (4.0, 9.0, 16.0, 26.0)  # camera distance in front of the facade
N_CANDIDATE_ANGLES = 48
TITLE_HEIGHT_PX = 28
TILES_PER_ROW = 8
CLUTTER_CLEARANCE_M = 3.0


def _clear_of_clutter(city: CityMap, points: np.ndarray) -> np.ndarray:
    """(N,) bool: no clutter object within CLUTTER_CLEARANCE_M of its outline (a view, not a car
    door)."""
    if not city.clutter:
        return np.ones(len(points), dtype=bool)
    centers = np.array([c.center for c in city.clutter], dtype=float)
    reach = np.array([c.radius_m for c in city.clutter], dtype=float) + CLUTTER_CLEARANCE_M
    distance = np.linalg.norm(points[:, None, :] - centers[None], axis=-1)
    return np.all(distance > reach, axis=1)


def building_viewpoints(city: CityMap, renderer: CameraRenderer, index: int) -> list[np.ndarray]:
    """Poses in free space looking at building ``index``'s centroid, one per VIEW_DISTANCES_M.

    Each pose keeps CLUTTER_CLEARANCE_M from clutter and prefers a direction whose optical axis the
    renderer labels as the building; the directions are spread around the building. If no direction
    sees the building, any such pose at that distance is used (its tile then shows the other label);
    none at all: no pose (a blank tile).
    """
    building = city.landmark_buildings[index]  # landmark class -> building
    footprint = np.asarray(city.buildings[building].footprint, dtype=float)
    centre = footprint.mean(axis=0)
    angles = np.linspace(0.0, 2 * np.pi, N_CANDIDATE_ANGLES, endpoint=False)
    outward = unit_directions(angles)
    own = city.facade_building == building
    t_exit, _ = ray_segment_hits(
        np.broadcast_to(centre, outward.shape),
        outward,
        city.facade_start[own],
        city.facade_end[own],
    )
    exit_m = np.max(np.where(np.isfinite(t_exit), t_exit, 0.0), axis=1)  # (A,)
    poses = []
    for view, distance_m in enumerate(VIEW_DISTANCES_M):
        position = centre + (exit_m + distance_m)[:, None] * outward
        candidates = np.column_stack([position, angles + np.pi])
        free = city.is_free(position) & _clear_of_clutter(city, position)
        sees = free & (renderer.labels(candidates) == index)
        # Rotate the preference so the views come from different sides.
        order = np.roll(np.arange(len(angles)), -view * len(angles) // len(VIEW_DISTANCES_M) - 5)
        for mask in (sees, free):
            hits = order[mask[order]]
            if len(hits):
                poses.append(candidates[hits[0]])
                break
    return poses


def _tile(image: np.ndarray, scale: int, title: str, subtitle: str, ok: bool) -> np.ndarray:
    big = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    tile = np.full((big.shape[0] + TITLE_HEIGHT_PX, big.shape[1], 3), 255, dtype=np.uint8)
    tile[TITLE_HEIGHT_PX:] = big
    cv2.putText(tile, title, (3, 11), cv2.FONT_HERSHEY_SIMPLEX, 0.36, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(
        tile,
        subtitle,
        (3, 24),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.36,
        (0, 110, 0) if ok else (200, 0, 0),
        1,
        cv2.LINE_AA,
    )
    return tile


def contact_sheet(
    city: CityMap, renderer: CameraRenderer, rng: np.random.Generator, scale: int = 3
) -> np.ndarray:
    """RGB uint8 sheet: for every building, one tile per viewpoint, titled name / label /
    distance."""
    names = city.landmark_names
    config = renderer.config
    blank = np.full(
        (config.height_px * scale + TITLE_HEIGHT_PX, config.width_px * scale, 3), 255, np.uint8
    )
    tiles = []
    for index, name in enumerate(names):
        poses = building_viewpoints(city, renderer, index)
        for pose in poses:
            label = renderer.label(pose)
            label_name = "none" if label == NONE_LABEL else names[label]
            tiles.append(
                _tile(
                    renderer.render(pose, rng),
                    scale,
                    f"{index} {name}",
                    f"label {label_name} ({pose[0]:.0f},{pose[1]:.0f})",
                    label == index,
                )
            )
        tiles.extend([blank] * (len(VIEW_DISTANCES_M) - len(poses)))
    tiles.extend([blank] * (-len(tiles) % TILES_PER_ROW))
    rows = [
        np.concatenate(tiles[i : i + TILES_PER_ROW], axis=1)
        for i in range(0, len(tiles), TILES_PER_ROW)
    ]
    gap = np.full((4, rows[0].shape[1], 3), 255, np.uint8) if rows else None
    return np.concatenate([part for row in rows for part in (row, gap)], axis=0) if rows else blank
