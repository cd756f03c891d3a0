"""Landmark image datasets rendered from the known city map.

Per building, viewpoints are drawn around its facades: a target point on a facade (some near
a facade edge, for partial views), a viewing direction up to ``max_off_normal_rad`` off the
facade normal, a distance in [min_distance_m, max_distance_m]; the camera looks at the target
(small yaw jitter). A pose is kept only if it lies in free space, in its split's region, and the
renderer's optical-axis label is that building (rejection sampling, vectorised with
``renderer.labels``). The "none" class (last index) has random free poses whose axis hits no
landmark within range (no building, or a non-landmark one); when the map has non-landmark
buildings, half of its candidate poses aim at their facades instead. Clutter is rendered by the
camera, so some views are occluded.

Train/test disjointness: the plane is tiled by a checkerboard of ``split_cell_m`` cells; train
poses lie in even cells, test poses in odd cells, each at least ``split_margin_m`` from its
cell's border, so every test camera is at least ``2 * split_margin_m`` from every train camera.
Each split draws from its own seed sequence ``SeedSequence((seed, split_code))``.

Route views (`make_route_dataset`): the camera poses come from the routes the formations drive
(world/route_views.py, the views robots actually get), each view with the dataset seed of its run
("groups": the validation split is by seed, since consecutive frames are near-duplicates) and an
importance weight ("weights": weighted statistics estimate those over the robots' own views).

Stored as .npz: uint8 images, int64 labels, float64 poses, (route views) int64 groups and float64
weights, and a JSON metadata string.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from world.city_map import CityMap

NONE_CLASS_NAME = "none"
SPLITS = ("train", "test")
SPLIT_CODES = {"train": 0, "test": 1}
DATASET_FORMAT = "swarm-landmark-dataset/2"  # 2: optional groups and weights (route views)
_READABLE_FORMATS = ("swarm-landmark-dataset/1", DATASET_FORMAT)


class Renderer(Protocol):
    """What the dataset needs from ``world.camera.CameraRenderer``."""

    def render(self, pose: np.ndarray, rng: np.random.Generator) -> np.ndarray: ...

    def render_batch(self, poses: np.ndarray, rngs: list) -> np.ndarray: ...

    def labels(self, poses: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class ViewpointConfig:
    """Distribution of training/test viewpoints (defaults give the shipped model's data)."""

    min_distance_m: float = 3.0
    max_distance_m: float = 35.0
    max_off_normal_rad: float = math.radians(70.0)
    edge_view_fraction: float = 0.3  # share of targets within edge_band_m of a facade end
    edge_band_m: float = 1.5
    yaw_jitter_rad: float = math.radians(4.0)
    split_cell_m: float = 8.0  # checkerboard cell separating train from test regions
    split_margin_m: float = 1.0  # test cameras >= 2 * margin from every train camera
    batch_size: int = 2048  # candidates per rejection round
    max_rounds: int = 200


@dataclass(frozen=True)
class LandmarkDataset:
    images: np.ndarray  # (N, H, W, 3) uint8
    labels: np.ndarray  # (N,) int64, class index (none = last)
    poses: np.ndarray  # (N, 3) float64 x [m], y [m], yaw [rad]
    metadata: dict
    groups: np.ndarray | None = None  # (N,) int64 dataset seed of each route view
    weights: np.ndarray | None = None  # (N,) float64 importance weight of each route view

    @property
    def class_names(self) -> list[str]:
        return list(self.metadata["class_names"])

    @property
    def n_classes(self) -> int:
        return len(self.metadata["class_names"])

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        extra = {} if self.groups is None else {"groups": self.groups, "weights": self.weights}
        np.savez_compressed(
            path,
            images=self.images,
            labels=self.labels,
            poses=self.poses,
            metadata=np.array(json.dumps(self.metadata, sort_keys=True)),
            **extra,
        )
        return path

    @classmethod
    def load(cls, path: str | Path) -> LandmarkDataset:
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                images, labels, poses = data["images"], data["labels"], data["poses"]
                metadata = json.loads(str(data["metadata"]))
                groups = data["groups"] if "groups" in data.files else None
                weights = data["weights"] if "weights" in data.files else None
        except (OSError, KeyError, ValueError, EOFError) as error:
            raise ValueError(f"{path}: not a landmark dataset ({error})") from None
        if images.dtype != np.uint8 or images.ndim != 4 or images.shape[-1] != 3:
            raise ValueError(
                f"{path}: images must be (N, H, W, 3) uint8, got {images.shape} {images.dtype}"
            )
        if not (len(images) == len(labels) == len(poses)):
            raise ValueError(f"{path}: images, labels and poses differ in length")
        if not isinstance(metadata, dict) or metadata.get("format") not in _READABLE_FORMATS:
            raise ValueError(f"{path}: unknown dataset format {metadata.get('format')!r}")
        names = metadata.get("class_names")
        if not isinstance(names, list) or not names:
            raise ValueError(f"{path}: metadata has no class_names")
        if len(labels) and (labels.min() < 0 or labels.max() >= len(names)):
            raise ValueError(f"{path}: labels outside [0, {len(names) - 1}]")
        if (groups is None) != (weights is None) or (
            groups is not None and not (len(groups) == len(weights) == len(labels))
        ):
            raise ValueError(f"{path}: groups and weights must both be there, one per image")
        if weights is not None and not (np.all(np.isfinite(weights)) and np.all(weights > 0)):
            raise ValueError(f"{path}: weights must be finite and > 0")
        return cls(
            images,
            labels.astype(np.int64),
            poses.astype(np.float64),
            metadata,
            None if groups is None else groups.astype(np.int64),
            None if weights is None else weights.astype(np.float64),
        )


def class_names_for(city: CityMap) -> list[str]:
    return [*city.landmark_names, NONE_CLASS_NAME]


def split_mask(points: np.ndarray, split: str, config: ViewpointConfig) -> np.ndarray:
    """(N,) bool: position lies in ``split``'s checkerboard cells, away from cell borders."""
    if split not in SPLIT_CODES:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    cell = np.asarray(points, dtype=float)[:, :2] / config.split_cell_m
    index = np.floor(cell)
    inner = config.split_margin_m / config.split_cell_m
    frac = cell - index
    away_from_border = np.all((frac >= inner) & (frac <= 1.0 - inner), axis=1)
    parity = (index[:, 0] + index[:, 1]).astype(np.int64) % 2
    return away_from_border & (parity == SPLIT_CODES[split])


def _facade_candidates(
    city: CityMap, landmark: int, n: int, rng: np.random.Generator, config: ViewpointConfig
) -> np.ndarray:
    """(n, 3) candidate poses looking at facades of one landmark class (-1: non-landmark
    buildings)."""
    facades = np.flatnonzero(city.facade_landmark == landmark)
    lengths = city.facade_length[facades]
    chosen = facades[rng.choice(len(facades), size=n, p=lengths / lengths.sum())]
    length = city.facade_length[chosen]
    # Position along the facade [m]: uniform, or within edge_band_m of either end (partial views).
    along_m = rng.uniform(0.0, 1.0, n) * length
    edge = rng.uniform(0.0, 1.0, n) < config.edge_view_fraction
    band_m = np.minimum(config.edge_band_m, 0.5 * length)
    offset_m = rng.uniform(0.0, 1.0, n) * band_m
    near_end = rng.uniform(0.0, 1.0, n) < 0.5
    along_m = np.where(edge, np.where(near_end, length - offset_m, offset_m), along_m)
    start, end = city.facade_start[chosen], city.facade_end[chosen]
    normal = city.facade_normal[chosen]
    target = start + (end - start) * (along_m / np.maximum(length, 1e-12))[:, None]
    off_normal = rng.uniform(-config.max_off_normal_rad, config.max_off_normal_rad, n)
    cos_a, sin_a = np.cos(off_normal), np.sin(off_normal)
    direction = np.stack(
        [cos_a * normal[:, 0] - sin_a * normal[:, 1], sin_a * normal[:, 0] + cos_a * normal[:, 1]],
        axis=1,
    )
    distance_m = rng.uniform(config.min_distance_m, config.max_distance_m, n)
    position = target + direction * distance_m[:, None]
    yaw = np.arctan2(-direction[:, 1], -direction[:, 0]) + rng.normal(0.0, config.yaw_jitter_rad, n)
    yaw = np.angle(np.exp(1j * yaw))  # wrap to (-pi, pi]
    return np.column_stack([position, yaw])


def _none_candidates(city: CityMap, n: int, rng: np.random.Generator) -> np.ndarray:
    xmin, ymin, xmax, ymax = city.bounds
    return np.column_stack(
        [rng.uniform(xmin, xmax, n), rng.uniform(ymin, ymax, n), rng.uniform(-math.pi, math.pi, n)]
    )


def sample_viewpoints(
    city: CityMap,
    renderer: Renderer,
    class_index: int,
    n: int,
    split: str,
    rng: np.random.Generator,
    config: ViewpointConfig = ViewpointConfig(),
) -> np.ndarray:
    """(n, 3) accepted poses of one class (``class_index == n_landmarks`` is "none")."""
    none = class_index == city.n_landmarks
    wanted_label = -1 if none else class_index
    accepted: list[np.ndarray] = []
    count = 0
    for _ in range(config.max_rounds):
        if count >= n:
            break
        if not none:
            poses = _facade_candidates(city, class_index, config.batch_size, rng, config)
        elif np.any(city.facade_landmark < 0):  # "none" = empty views and non-landmark facades
            half = config.batch_size // 2
            poses = np.concatenate(
                [
                    _none_candidates(city, config.batch_size - half, rng),
                    _facade_candidates(city, -1, half, rng, config),
                ]
            )
        else:
            poses = _none_candidates(city, config.batch_size, rng)
        keep = city.is_free(poses[:, :2]) & split_mask(poses, split, config)
        poses = poses[keep]
        if len(poses):
            poses = poses[np.asarray(renderer.labels(poses)) == wanted_label]
        accepted.append(poses)
        count += len(poses)
    if count < n:
        name = class_names_for(city)[class_index]
        raise ValueError(
            f"could only sample {count} of {n} {split} viewpoints of class {name!r} "
            f"in {config.max_rounds} rounds; relax the ViewpointConfig"
        )
    return np.concatenate(accepted)[:n]


def make_dataset(
    city: CityMap,
    renderer: Renderer,
    per_class: int,
    seed: int,
    split: str,
    camera_summary: dict,
    config: ViewpointConfig = ViewpointConfig(),
) -> LandmarkDataset:
    """Render ``per_class`` images of every class (landmarks, then "none") for one split."""
    if per_class < 1:
        raise ValueError(f"per_class must be >= 1, got {per_class}")
    if split not in SPLIT_CODES:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    pose_seq, render_seq = np.random.SeedSequence((seed, SPLIT_CODES[split])).spawn(2)
    pose_rng, render_rng = np.random.default_rng(pose_seq), np.random.default_rng(render_seq)
    names = class_names_for(city)
    poses = np.concatenate(
        [
            sample_viewpoints(city, renderer, c, per_class, split, pose_rng, config)
            for c in range(len(names))
        ]
    )
    labels = np.repeat(np.arange(len(names), dtype=np.int64), per_class)
    images = np.stack([renderer.render(pose, render_rng) for pose in poses]).astype(np.uint8)
    metadata = {
        "format": DATASET_FORMAT,
        "views": "facade",
        "map_id": city.map_id,
        "map_name": city.name,
        "class_names": names,
        "seed": int(seed),
        "split": split,
        "seed_sequence": [int(seed), SPLIT_CODES[split]],
        "per_class": int(per_class),
        "camera": camera_summary,
        "viewpoints": asdict(config),
        "image_shape": list(images.shape[1:]),
    }
    return LandmarkDataset(images, labels, poses, metadata)


def stratified_split(
    labels: np.ndarray, fraction: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Indices (train, val): ``fraction`` of each class (at least one if the class has two)."""
    train, val = [], []
    for c in np.unique(labels):
        members = rng.permutation(np.flatnonzero(labels == c))
        n_val = int(round(fraction * len(members)))
        n_val = min(max(n_val, 1 if len(members) > 1 and fraction > 0 else 0), len(members) - 1)
        val.append(members[:n_val])
        train.append(members[n_val:])
    return np.sort(np.concatenate(train)), np.sort(np.concatenate(val))


def validation_split(
    labels: np.ndarray, groups: np.ndarray | None, fraction: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Indices (train, val) of the validation split `train` carves: by class (stratified_split)
    for standard datasets; by group for route views (``fraction`` of the dataset seeds, at least
    one, held out whole: consecutive frames of one run are near-duplicates; negative groups,
    images of the facade generator, always train)."""
    if groups is None:
        return stratified_split(labels, fraction, rng)
    seeds = np.unique(groups[groups >= 0])
    if len(seeds) < 2 or fraction <= 0:
        return np.arange(len(labels)), np.zeros(0, dtype=np.int64)
    n_val = min(max(int(round(fraction * len(seeds))), 1), len(seeds) - 1)
    held_out = rng.permutation(seeds)[:n_val]
    in_val = np.isin(groups, held_out)
    return np.flatnonzero(~in_val), np.flatnonzero(in_val)


def dataset_path(directory: str | Path, split: str) -> Path:
    return Path(directory) / f"{split}.npz"


def resolve_dataset_file(path: str | Path, split: str = "test") -> Path:
    """A dataset file, or ``<dir>/<split>.npz`` when given a directory."""
    path = Path(path)
    if path.is_dir():
        path = dataset_path(path, split)
    if not path.is_file():
        raise ValueError(f"dataset file {path} does not exist")
    return path


def route_class_index(labels: np.ndarray, city: CityMap) -> np.ndarray:
    """Camera labels (landmark id, or -1 = none) -> class indices (none = last)."""
    return class_index(labels, city.n_landmarks + 1)


def class_index(labels: np.ndarray, n_classes: int) -> np.ndarray:
    """Camera labels (landmark id, or -1 = none) -> indices into vectors of n_classes (none =
    the last, n_classes - 1)."""
    labels = np.asarray(labels, dtype=np.int64)
    return np.where(labels < 0, n_classes - 1, labels)


def make_route_dataset(
    city: CityMap,
    renderer: Renderer,
    views: dict,
    seed: int,
    split: str,
    camera_summary: dict,
    extra_metadata: dict,
) -> LandmarkDataset:
    """Render the route views `views` (world.route_views.route_view_poses) for one split; every
    image gets its own camera-noise stream from SeedSequence((seed, split code, 1))."""
    if split not in SPLIT_CODES:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    poses = np.asarray(views["poses"], dtype=np.float64)
    render_rng = np.random.default_rng(np.random.SeedSequence((seed, SPLIT_CODES[split], 1)))
    images = np.empty(
        (len(poses), renderer.config.height_px, renderer.config.width_px, 3), np.uint8
    )
    batch = 256
    for start in range(0, len(poses), batch):
        chunk = poses[start : start + batch]
        rngs = [
            np.random.default_rng(s) for s in render_rng.bit_generator.seed_seq.spawn(len(chunk))
        ]
        images[start : start + len(chunk)] = renderer.render_batch(chunk, rngs)
    labels = route_class_index(views["labels"], city)
    metadata = {
        "format": DATASET_FORMAT,
        "views": "route",
        "map_id": city.map_id,
        "map_name": city.name,
        "class_names": class_names_for(city),
        "seed": int(seed),
        "split": split,
        "seed_sequence": [int(seed), SPLIT_CODES[split], 1],
        "camera": camera_summary,
        "image_shape": list(images.shape[1:]),
        "near_edge_share": float(np.mean(views["near_edge"])),
        **extra_metadata,
    }
    return LandmarkDataset(
        images,
        labels,
        poses,
        metadata,
        np.asarray(views["groups"], dtype=np.int64),
        np.asarray(views["weights"], dtype=np.float64),
    )
