"""What both runs build from a RunConfig: the city, the classifier (threads pinned), the pipelines
and the run's metadata. Used by `swarm sim` (deploy.sim.in_process) and by the world and agent
processes of `swarm run` (deploy.runtime), so both start from the same objects.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from agent.classifier import LandmarkClassifier, default_model_path
from agent.classifier.card import card_path
from agent.fusion import calibrated_fusion
from agent.robot import RobotPipeline
from agent.start import StartPrior, check_start
from deploy.config import ConfigError, RunConfig
from world.default_map import default_city
from world.env import formation_start_progress_m
from world.formation import FormationController
from world.link_events import LinkEvent
from world.map_file import load_map


def load_city(config: RunConfig):
    """The run's city: ``config.map_path`` or the shipped default."""
    return default_city() if config.map_path is None else load_map(config.map_path)


def pin_compute_threads(n_threads: int) -> None:
    """One thread per agent process (config.agent.torch_threads, default 1) for BLAS / OpenMP (via
    threadpoolctl, also for libraries loaded later: they are limited again on each call here) and
    OpenCV (the CNN). Two OpenBLAS threads stalled estimate() 21x when the other core was busy, and
    several agents share a board's cores anyway."""
    threadpool_limits(limits=n_threads)
    cv2.setNumThreads(n_threads)


def load_classifier(config: RunConfig, city):
    """The CNN (ONNX via cv2.dnn, no torch); pins this process to config.agent.torch_threads
    threads first (both `swarm sim` and every agent process of `swarm run` load their classifier
    here)."""
    pin_compute_threads(config.agent.torch_threads)
    model_path = (
        Path(config.model_path) if config.model_path is not None else Path(default_model_path())
    )
    if not (model_path.is_file() or model_path.with_suffix(".onnx").is_file()):
        raise ConfigError(
            f"{model_path}: classifier model not found (train one with `swarm classifier train`)"
        )
    classifier = LandmarkClassifier.load(
        model_path,
        city,
        threads=config.agent.torch_threads,  # ONNX via cv2.dnn
        camera=config.world.camera,
    )
    if (
        config.agent.filter.measurement.view_calibration == "card"
        and classifier.view_calibration is None
    ):
        raise ConfigError(
            f"{card_path(model_path)}: the model card has no view calibration, which "
            f'agent.filter.measurement.view_calibration = "card" needs: train the '
            f"model with `swarm classifier train` (it fits one), fit one with `swarm classifier "
            f"calibrate-views --model {model_path}`, or run with the vector as it is "
            f'(view_calibration = "off", the default and the paper)'
        )
    try:
        calibrated_fusion(config.agent.fusion, classifier.fusion_calibration)
    except ValueError as error:
        raise ConfigError(
            f"{card_path(model_path)}: {error}: fit it with `swarm classifier calibrate-fusion "
            f"--model {model_path}` (swarm classifier train does), or run with "
            f'agent.fusion.calibration = "off" (the config\'s exponents)'
        ) from None
    return classifier


def resolve_start(config: RunConfig, city) -> RunConfig:
    """``config`` with its start knowledge worked out for this run and checked against the map
    (agent.start.check_start: ValueError, one line naming the option, before anything starts).

    ``pose_source = "formation"``: the user states the world config's formation start, the route
    point where (world.formation.start, seed) puts the formation centre, facing along the route.
    Every robot gets that one pose as its prior mean (the user's knowledge of the formation, not of
    each robot's slot or of the truth); the robots' own offsets from it are what the sigma covers.
    """
    start = config.agent.start
    if start.kind == "pose" and start.pose_source == "formation":
        controller = FormationController(city, config.world.formation, config.world.n_robots)
        controller.reset(
            formation_start_progress_m(config.seed, config.world, controller.route_length_m)
        )
        pose = tuple(float(v) for v in controller.centre_pose())
        start = dataclasses.replace(start, pose_source="given", pose=pose)
        config = dataclasses.replace(config, agent=dataclasses.replace(config.agent, start=start))
    check_start(config.agent.start, city, config.world.n_robots)
    return config


def make_pipeline(config: RunConfig, city, classifier, robot_id: int) -> RobotPipeline:
    """Robot ``robot_id``'s RobotPipeline, built the same way in `swarm sim` and in an agent."""
    config = resolve_start(config, city)
    return RobotPipeline(
        robot_id,
        city,
        config.agent,
        classifier,
        config.seed,
        config.world.time_step_s,
        config.world.comm_range_m,
        swarm_size=config.world.n_robots,
    )


def make_pipelines(config: RunConfig, city, classifier) -> dict:
    """One RobotPipeline per robot id (the in-process run; an agent process builds its own one)."""
    return {i: make_pipeline(config, city, classifier, i) for i in range(config.world.n_robots)}


def run_metadata(
    config: RunConfig, city, events: list[LinkEvent], mode: str = "in_process"
) -> dict:
    """Everything a RunLog / recording needs besides the per-step data (JSON-safe)."""
    return {
        "config": config.to_dict(),
        "seed": config.seed,
        "fusion": config.agent.fusion.mode,
        "n_robots": config.world.n_robots,
        "steps": config.steps,
        "time_step_s": config.world.time_step_s,
        "map_id": city.map_id,
        "map_name": city.name,
        "map": {
            "id": city.map_id,
            "name": city.name,
            "bounds": [float(v) for v in city.bounds],
            "buildings": [
                {
                    "id": int(b.id),
                    "name": b.name,
                    "footprint": np.asarray(b.footprint, dtype=float).tolist(),
                    "height_m": float(b.height_m),
                    "rgb": [int(c) for c in b.appearance.base_rgb],
                }
                for b in city.buildings
            ],
        },
        "link_events": [e.to_dict() for e in events],
        "mode": mode,
        # what each robot was told at the start (agent/start.py), e.g. "global"
        "start": start_descriptions(config, city),
    }


def start_descriptions(config: RunConfig, city) -> list[str]:
    """One line per robot: the start knowledge it begins from (global, initial pose, region)."""
    start = resolve_start(config, city).agent.start
    return [StartPrior(start, i).describe() for i in range(config.world.n_robots)]
