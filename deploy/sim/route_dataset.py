"""The classifier's route dataset: the views robots actually get, rendered by the world's camera.

Poses along the routes the formations drive (world.route_views, dataset seeds < 1000), labelled by
the particle filter's own expected measurement (`filter_labeller`: the first facade on the optical
axis within the filter's camera range, eqs 18-19, with the compiled ray cast, the rule the filter
compares the vector with; with labels "filter" also, where the axis sees no landmark and the
near-miss term expects the landmark beside it, that landmark), rendered with the world's camera and
noise. The train split may also hold `facade_per_class` images per class of the facade generator
(agent.classifier.dataset.make_dataset: every landmark seen from many distances and angles, also
those the routes pass rarely); those carry group -1 and weight 1 and are never held out for
validation.
"""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from agent.classifier.dataset import LandmarkDataset, make_dataset, make_route_dataset
from agent.measurement_model import FacadeMeasurementModel, expects_near_miss_landmark
from deploy.config import RunConfig
from world.city_map import CityMap
from world.route_views import RouteViewConfig, route_view_poses

FACADE_GROUP = -1  # group of the facade generator's images in a route dataset


LABEL_RULES = ("axis", "filter")


def filter_labeller(city: CityMap, config: RunConfig, rule: str = "axis"):
    """poses (N, 3) -> (N,) landmark id or -1 (none), by the filter's expected measurement: "axis"
    the landmark on the optical axis (eqs 18-19; the shipped model's labels); "filter" the class
    the filter expects most, i.e. also, where the near-miss term expects the landmark beside an
    empty axis more than "none" (`expects_near_miss_landmark`), that landmark (a ValueError if
    the config's near-miss term expects none)."""
    if rule not in LABEL_RULES:
        raise ValueError(f"label rule must be one of {LABEL_RULES}, got {rule!r}")
    measurement = config.agent.filter.measurement
    if rule == "filter" and not expects_near_miss_landmark(measurement):
        raise ValueError(
            f"labels 'filter': the run config's near-miss term (near_miss_deg "
            f"{measurement.near_miss_deg:g}, near_miss_weight {measurement.near_miss_weight:g}) "
            f"expects no landmark beside the axis (it needs deg > 0 and weight > 0.5): the labels "
            f"would be the axis rule's, give --labels axis"
        )
    model = FacadeMeasurementModel(city, measurement, config.agent.filter.ray_cast)
    if rule == "axis":
        return model.expected_building

    def labels(poses: np.ndarray) -> np.ndarray:
        view = model.view(poses)
        return np.where(view.building >= 0, view.building, view.near)

    return labels


def label_rule(config: RunConfig, rule: str = "axis") -> dict:
    """What filter_labeller labels by, as the dataset and the model card record it."""
    if rule == "axis":
        return {"rule": "axis", "near_miss_deg": 0.0}
    near_miss_deg = config.agent.filter.measurement.near_miss_deg
    return {"rule": "axis+near-miss", "near_miss_deg": near_miss_deg}


def make_route_split(
    config: RunConfig,
    city: CityMap,
    renderer,
    formations: list[str],
    seeds: list[int],
    n_views: int,
    split: str,
    seed: int,
    camera_summary: dict,
    facade_per_class: int = 0,
    route_config: RouteViewConfig | None = None,
    labels: str = "axis",
) -> LandmarkDataset:
    """One split of route views (plus facade images in the train split, see the module), labelled
    by `labels` (filter_labeller)."""
    if max(seeds) >= 1000:
        raise ValueError(
            f"dataset seeds must be < 1000 (seeds >= 1000 are for evaluation), got {max(seeds)}"
        )
    route_config = RouteViewConfig() if route_config is None else route_config
    rng = np.random.default_rng(np.random.SeedSequence((seed, 11, 0 if split == "train" else 1)))
    views = route_view_poses(
        city,
        config.world,
        formations,
        seeds,
        n_views,
        filter_labeller(city, config, labels),
        rng,
        route_config,
    )
    extra = {
        "formations": formations,
        "dataset_seeds": seeds,
        "route_views": asdict(route_config),
        "candidates": views["candidates"],
        "candidate_label_counts": {str(k): v for k, v in views["candidate_label_counts"].items()},
        "label_rule": label_rule(config, labels),
        "facade_per_class": int(facade_per_class) if split == "train" else 0,
    }
    data = make_route_dataset(city, renderer, views, seed, split, camera_summary, extra)
    if split != "train" or facade_per_class <= 0:
        return data
    facade = make_dataset(city, renderer, facade_per_class, seed, "train", camera_summary)
    return LandmarkDataset(
        np.concatenate([data.images, facade.images]),
        np.concatenate([data.labels, facade.labels]),
        np.concatenate([data.poses, facade.poses]),
        {**data.metadata, "facade_viewpoints": facade.metadata["viewpoints"]},
        np.concatenate([data.groups, np.full(len(facade.labels), FACADE_GROUP, dtype=np.int64)]),
        np.concatenate([data.weights, np.ones(len(facade.labels))]),
    )
