"""`swarm classifier ...` commands: dataset, train, eval (thin shell over agent.classifier)."""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from agent.classifier.calibration import (
    calibration_report,
    fit_temperature,
    route_calibration,
    training_validation_indices,
    view_calibration_record,
)
from agent.classifier.card import card_path, read_card
from agent.classifier.dataset import (
    LandmarkDataset,
    dataset_path,
    make_dataset,
    resolve_dataset_file,
)
from agent.classifier.evaluate import evaluate_classifier, evaluate_probabilities, plot_confusion
from agent.classifier.inference import LandmarkClassifier, default_model_path
from deploy.cli.common import fail, load_map_or_default, need_file
from deploy.config import parse_seeds
from world.config import WorldConfig
from world.default_map import default_city

app = typer.Typer(no_args_is_help=True, rich_markup_mode=None)
console = Console()


class SplitChoice(StrEnum):
    train = "train"
    test = "test"
    both = "both"


FormationsOption = Annotated[
    str, typer.Option(help="Comma-separated formations: line, spread, split.")
]
RunStepsOption = Annotated[int, typer.Option(min=1, help="Time steps per run.")]
FitSeedsOption = Annotated[
    str, typer.Option(help="Simulated runs to fit on (seeds < 1000: tuning seeds).")
]
RunConfigOption = Annotated[
    Path | None,
    typer.Option("--config", help="Base RunConfig TOML file (map, camera, robots, fusion)."),
]
MapOption = Annotated[
    Path | None,
    typer.Option(
        "--map",
        exists=True,
        dir_okay=False,
        help="Map file (JSON or GeoJSON); default: the shipped city.",
    ),
]


def _camera_summary(camera_config) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(camera_config).items()}


class ArchChoice(StrEnum):
    route = "route"
    paper = "paper"


# training's horizontal-shift augmentation, px either way: a facade image's label does not depend
# on where the facade sits in it; a route view's does (the first facade on the optical axis, the
# centre column), so shifting a route view by k px (0.94 deg each) trains the CNN to read a landmark
# k px beside the axis as that landmark (docs/estimation.md section 8e)
FACADE_SHIFT_PX = 4
ROUTE_SHIFT_PX = 0
ARCHITECTURES = {ArchChoice.route: ((16, 32, 64), 64), ArchChoice.paper: ((8, 16, 32), 64)}


class ViewsChoice(StrEnum):
    route = "route"
    facade = "facade"


class LabelRuleChoice(StrEnum):  # deploy.sim.route_dataset.LABEL_RULES, view_report's
    axis = "axis"
    filter = "filter"


LABEL_RULE_HELP = (
    "axis: the landmark on the optical axis, else none (eqs 18-19; the shipped model's labels); "
    "filter: the class the filter expects most, i.e. also, where the near-miss term expects the "
    "landmark beside an empty axis, that landmark (tried: docs/estimation.md section 8d)."
)


def _formations(text: str) -> list[str]:
    from world.config import FORMATION_PRESETS

    formations = [f.strip() for f in text.split(",") if f.strip()]
    bad = [f for f in formations if f not in FORMATION_PRESETS]
    if bad or not formations or len(set(formations)) != len(formations):
        raise fail(
            f"--formation must list distinct formations of {', '.join(FORMATION_PRESETS)}, got "
            f"{text!r}"
        )
    return formations


def _tuning_seeds(text: str, option: str) -> list[int]:
    try:
        seeds = parse_seeds(text)
    except ValueError as error:
        raise fail(f"{option}: {error}") from None
    if max(seeds) >= 1000:
        raise fail(f"{option}: seeds >= 1000 are for evaluation; take seeds < 1000, got {text!r}")
    return seeds


@app.command()
def dataset(
    out: Annotated[Path, typer.Option(help="Output directory (train.npz / test.npz).")],
    map_path: MapOption = None,
    views: Annotated[
        ViewsChoice,
        typer.Option(
            help="route: the views robots get along the formations' routes (labelled by the "
            "filter's expected measurement); facade: landmarks from many distances and angles "
            "(the paper's kind of data set, the shipped paper model's)."
        ),
    ] = ViewsChoice.route,
    seeds: Annotated[
        str, typer.Option(help="route: dataset seeds of the train split's runs (< 1000).")
    ] = "100-199",
    test_seeds: Annotated[
        str, typer.Option(help="route: dataset seeds of the test split's runs (< 1000).")
    ] = "900-909",
    formation: Annotated[
        str, typer.Option(help="route: comma-separated formations whose routes are drawn.")
    ] = "line,spread,split",
    steps: Annotated[int, typer.Option(min=1, help="route: steps of each drawn run.")] = 400,
    n_train: Annotated[int, typer.Option(min=1, help="route: views in the train split.")] = 90000,
    n_test: Annotated[int, typer.Option(min=1, help="route: views in the test split.")] = 10000,
    facade_per_class: Annotated[
        int,
        typer.Option(min=0, help="route: facade images per class added to the train split."),
    ] = 40,
    labels: Annotated[
        LabelRuleChoice, typer.Option(help="route: each view's class. " + LABEL_RULE_HELP)
    ] = LabelRuleChoice.axis,
    config_file: Annotated[
        Path | None,
        typer.Option(
            "--config", help="RunConfig TOML (robots, camera, route, filter range) of the runs."
        ),
    ] = None,
    per_class: Annotated[
        int, typer.Option(min=1, help="facade: images per class (landmarks and none).")
    ] = 80,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the view sampling and rendering.")] = 0,
    split: Annotated[
        SplitChoice, typer.Option(help="Which split(s) to render.")
    ] = SplitChoice.both,
) -> None:
    """Render a landmark dataset: by default the robots' own views along the routes."""
    # lazy import: loads cv2 only when this command runs (swarm start-up time)
    from deploy.config import ConfigError, load_config
    from world.camera import CameraRenderer

    need_file(config_file, "config file")
    if out.exists() and not out.is_dir():
        raise fail(f"{out}: --out must be a directory (train.npz / test.npz go there), got a file")
    try:
        config = load_config(config_file)
    except ConfigError as error:
        raise fail(str(error)) from None
    if map_path is not None:
        config = config.replace(map_path=str(map_path))
    city = load_map_or_default(Path(config.map_path) if config.map_path else None)
    camera_config = config.world.camera if views is ViewsChoice.route else WorldConfig().camera
    renderer = CameraRenderer(city, camera_config)
    splits = ["train", "test"] if split is SplitChoice.both else [split.value]
    if views is ViewsChoice.route:
        from deploy.sim.route_dataset import make_route_split
        from world.route_views import RouteViewConfig

        formations = _formations(formation)
        split_seeds = {
            "train": _tuning_seeds(seeds, "--seeds"),
            "test": _tuning_seeds(test_seeds, "--test-seeds"),
        }
        if set(split_seeds["train"]) & set(split_seeds["test"]):
            raise fail("--seeds and --test-seeds must not share a seed (test views are new runs)")
    for name in splits:
        start = time.perf_counter()
        try:
            if views is ViewsChoice.route:
                n = n_train if name == "train" else n_test
                with console.status(f"drawing and rendering {n} route views ({name})"):
                    data = make_route_split(
                        config,
                        city,
                        renderer,
                        formations,
                        split_seeds[name],
                        n,
                        name,
                        seed,
                        _camera_summary(camera_config),
                        facade_per_class if name == "train" else 0,
                        RouteViewConfig(steps=steps),
                        labels.value,
                    )
            else:
                with console.status(
                    f"rendering {name} split ({per_class} x {city.n_landmarks + 1} classes)"
                ):
                    data = make_dataset(
                        city, renderer, per_class, seed, name, _camera_summary(camera_config)
                    )
        except ValueError as error:
            raise fail(str(error)) from None
        path = data.save(dataset_path(out, name))
        console.print(
            f"{name}: {len(data.labels)} images -> {path} "
            f"({path.stat().st_size / 1e6:.2f} MB, {time.perf_counter() - start:.1f} s)"
        )


@app.command()
def train(
    data: Annotated[
        Path,
        typer.Option(
            exists=True, help="Dataset directory (train.npz; test.npz if present) or a .npz."
        ),
    ],
    out: Annotated[
        Path, typer.Option(help="Model weights file (.pt); the card goes beside it (.json).")
    ],
    seed: Annotated[
        int, typer.Option(min=0, help="Seed of torch and of the validation split.")
    ] = 0,
    epochs: Annotated[int, typer.Option(min=1, help="Most training epochs.")] = 60,
    patience: Annotated[
        int,
        typer.Option(min=1, help="Stop after this many epochs without a better validation loss."),
    ] = 10,
    map_path: Annotated[
        Path | None,
        typer.Option(
            "--map",
            exists=True,
            dir_okay=False,
            help="Check that the dataset was rendered from this map (map_id).",
        ),
    ] = None,
    config_file: Annotated[
        Path | None,
        typer.Option(
            "--config",
            help="Route datasets: the RunConfig TOML the dataset was drawn with (route, robots), "
            "for the fusion calibration's runs.",
        ),
    ] = None,
    fusion_seeds: Annotated[
        str,
        typer.Option(
            help="Route datasets: tuning seeds (< 1000) of the simulated runs the fusion "
            "calibration is fitted on (swarm classifier calibrate-fusion)."
        ),
    ] = "0-5",
    arch: Annotated[
        ArchChoice,
        typer.Option(
            help="paper: conv 8-16-32, fc 64, the paper's 5-layer network (both shipped models, "
            "agent/models/default.* and paper.*); route: conv 16-32-64, fc 64 (wider, 4x the "
            "multiply-adds; not shipped)."
        ),
    ] = ArchChoice.paper,
    shift_px: Annotated[
        int | None,
        typer.Option(
            min=0,
            max=16,
            help="Augmentation: horizontal shift, at most this many pixels either way (the "
            "image's edge columns repeated). Default: 0 for route views (their label is what the "
            "centre column sees, so a shifted view has another label), 4 for facade images.",
        ),
    ] = None,
) -> None:
    """Train the CNN (early stopping on a validation split) and save weights + model card; on a
    route dataset also fit its temperature and view calibration on the held-out route views, so
    the model is ready to run."""
    from rich.progress import Progress

    # lazy import: loads torch only when this command runs (swarm start-up time)
    from agent.classifier.model import save_model
    from agent.classifier.train import TrainConfig, train_classifier

    try:
        train_set = LandmarkDataset.load(resolve_dataset_file(data, "train"))
    except ValueError as error:  # no train.npz in the folder, not a dataset file
        raise fail(str(error)) from None
    if map_path is None and train_set.metadata.get("map_id") != default_city().map_id:
        raise fail(
            f"{data}: the dataset was rendered from map {train_set.metadata.get('map_name')!r}, "
            f"not the default city: give it with --map"
        )
    if map_path is not None:
        city = load_map_or_default(map_path)
        if train_set.metadata.get("map_id") != city.map_id:
            raise fail(
                f"{data}: dataset was rendered from map {train_set.metadata.get('map_name')!r} "
                f"(map_id {train_set.metadata.get('map_id')}), not {map_path} (map_id "
                f"{city.map_id})"
            )
    channels, hidden = ARCHITECTURES[arch]
    if shift_px is None:
        shift_px = ROUTE_SHIFT_PX if train_set.groups is not None else FACADE_SHIFT_PX
    config = TrainConfig(
        seed=seed,
        epochs=epochs,
        patience=patience,
        channels=channels,
        hidden=hidden,
        max_shift_px=shift_px,
    )
    with Progress(console=console, transient=False) as progress:
        task = progress.add_task("training", total=epochs)

        def on_epoch(record: dict) -> None:
            progress.update(
                task,
                advance=1,
                description=(
                    f"epoch {record['epoch']} loss {record['train_loss']:.3f} "
                    f"val {record['val_loss']:.3f} acc {record['val_accuracy']:.3f}"
                ),
            )

        result = train_classifier(train_set, config, on_epoch)
    meta = train_set.metadata
    card = {
        "map_id": meta["map_id"],
        "map_name": meta["map_name"],
        "class_names": meta["class_names"],
        "image_size": {
            "height_px": train_set.images.shape[1],
            "width_px": train_set.images.shape[2],
        },
        "camera": meta["camera"],
        "train_seed": seed,
        "dataset_seed": meta["seed"],
        "dataset_sizes": {"train": result.n_train, "validation": result.n_val},
        "train_time_s": round(result.train_time_s, 2),
        "best_epoch": result.best_epoch,
        "validation_accuracy": result.best_val_accuracy,
        "train_config": {
            k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(config).items()
        },
        "arch": arch.value,
        "views": meta.get("views", "facade"),
        "viewpoints": meta.get("viewpoints", meta.get("route_views")),
    }
    if "label_rule" in meta:  # route views: the expected measurement they were labelled by
        card["label_rule"] = meta["label_rule"]
    if train_set.groups is not None:  # route views: temperature and view calibration now
        route = np.flatnonzero(train_set.groups >= 0)
        val_idx = np.intersect1d(
            training_validation_indices(train_set.labels, card, train_set.groups), route
        )
        logits = LandmarkClassifier.from_torch(result.model, card).logits_batch(
            train_set.images[val_idx]
        )
        card["calibration"], card["view_calibration"] = route_calibration(
            logits, train_set.labels[val_idx], train_set.weights[val_idx], meta["class_names"]
        )
    test_file = dataset_path(data, "test") if data.is_dir() else None
    if test_file is not None and test_file.is_file():
        test_set = LandmarkDataset.load(test_file)
        classifier = LandmarkClassifier.from_torch(result.model, card)
        metrics = evaluate_probabilities(
            classifier.predict_batch(test_set.images),
            test_set.labels,
            classifier.class_names,
            classifier.has_none_class,
        )
        card["test"] = {
            "dataset_seed": test_set.metadata["seed"],
            "n": metrics.n,
            "accuracy": metrics.accuracy,
            "accuracy_landmarks_only": metrics.accuracy_landmarks_only,
            "accuracy_landmark_images": metrics.accuracy_landmark_images,
        }
        card["dataset_sizes"]["test"] = metrics.n
    weights, card_file = save_model(result.model, card, out)
    console.print(
        f"best epoch {result.best_epoch}, val acc {result.best_val_accuracy:.3f}, "
        f"{result.train_time_s:.1f} s -> {weights} ({weights.stat().st_size / 1e3:.0f} kB), "
        f"{card_file}"
    )
    if "test" in card:
        console.print(
            f"test accuracy {card['test']['accuracy']:.3f}, landmarks only "
            f"{card['test']['accuracy_landmarks_only']:.3f}"
        )
    if "view_calibration" in card:
        view = card["view_calibration"]
        console.print(
            f"temperature {card['calibration']['temperature']:.3f}; view calibration on "
            f"{view['n']} held-out route views: empty read as a landmark "
            f"{view['none_read_as_landmark']:.3f}, landmark views right "
            f"{view['landmark_accuracy']:.3f}"
        )
        record = _fit_fusion_record(
            weights,
            fusion_seeds,
            ",".join(meta.get("formations", ["line"])),
            int(meta.get("route_views", {}).get("steps", 400)),
            config_file,
            map_path,
        )
        card = read_card(weights)
        card["fusion_calibration"] = record
        card_file.write_text(json.dumps(card, indent=2, sort_keys=True) + "\n", encoding="utf-8")
        console.print(
            f"fusion calibration: neighbour exponent {record['neighbour_exponent']:g}, fused "
            f"exponent {record['fused_exponent']:g} -> {card_file}"
        )


@app.command()
def export(
    model: Annotated[
        Path,
        typer.Option(
            exists=True, dir_okay=False, help="Model weights (.pt); X.onnx is written beside it."
        ),
    ],
) -> None:
    """Export the CNN to ONNX beside its weights (what agents run, without torch) and record it in
    the card."""
    # lazy import: loads torch only when this command runs (swarm start-up time)
    from agent.classifier.model import export_saved_model

    try:
        path = export_saved_model(model)
    except ValueError as error:
        raise fail(str(error)) from None
    console.print(f"{model} -> {path} ({path.stat().st_size / 1e3:.0f} kB)")


@app.command()
def calibrate(
    model: Annotated[
        Path,
        typer.Option(
            exists=True, dir_okay=False, help="Model weights (.pt); its card (.json) is updated."
        ),
    ],
    data: Annotated[
        Path,
        typer.Option(
            exists=True, help="The dataset directory (train.npz) the model was trained on."
        ),
    ],
    test: Annotated[
        Path | None,
        typer.Option(
            exists=True, help="Optional test set (dir or .npz): ECE before/after is recorded."
        ),
    ] = None,
    map_path: MapOption = None,
) -> None:
    """Fit the softmax temperature on the training run's validation split; store it in the model
    card."""
    try:
        classifier = LandmarkClassifier.load(model, load_map_or_default(map_path))
        train_set = LandmarkDataset.load(resolve_dataset_file(data, "train"))
        card = dict(classifier.card)
        if train_set.metadata.get("seed") != card.get("dataset_seed"):
            raise ValueError(
                f"{data}: dataset seed {train_set.metadata.get('seed')} is not the model's "
                f"training dataset seed {card.get('dataset_seed')}"
            )
        val_idx = training_validation_indices(train_set.labels, card)
        val_logits = classifier.logits_batch(train_set.images[val_idx])
        temperature = fit_temperature(val_logits, train_set.labels[val_idx])
        calibration = {
            "temperature": temperature,
            "method": "temperature scaling, NLL on the validation split",
            "validation": calibration_report(val_logits, train_set.labels[val_idx], temperature),
        }
        if test is not None:
            test_set = LandmarkDataset.load(resolve_dataset_file(test, "test"))
            calibration["test"] = {
                "dataset_seed": test_set.metadata.get("seed"),
                **calibration_report(
                    classifier.logits_batch(test_set.images), test_set.labels, temperature
                ),
            }
    except ValueError as error:
        raise fail(str(error)) from None
    card["calibration"] = calibration
    path = card_path(model)
    path.write_text(json.dumps(card, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    console.print(f"temperature {temperature:.3f} -> {path}")
    for split in ("validation", "test"):
        if split in calibration:
            r = calibration[split]
            console.print(
                f"{split} (n={r['n']}): NLL {r['nll_before']:.3f} -> {r['nll_after']:.3f}, "
                f"ECE {r['ece_before']:.3f} -> {r['ece_after']:.3f}"
            )


@app.command("calibrate-views")
def calibrate_views(
    model: Annotated[
        Path,
        typer.Option(
            exists=True, dir_okay=False, help="Model weights (.pt); its card (.json) is updated."
        ),
    ],
    seeds: Annotated[
        str,
        typer.Option(
            help="Simulated runs to fit on: a range 0-39, a list 3,5,8. Seeds >= 1000 are for "
            "evaluation and refused."
        ),
    ] = "0-39",
    formation: FormationsOption = "line,spread,split",
    steps: RunStepsOption = 400,
    config_file: RunConfigOption = None,
    map_path: MapOption = None,
) -> None:
    """Fit the view calibration: per-class weights for the CNN's mistakes on the robots' own views
    (most views show no landmark, and the CNN reads some of them as one), from simulated runs
    whose true labels the world knows; store it in the model card. The measurement model uses it
    (agent.filter.measurement.view_calibration = "card")."""
    from deploy.config import ConfigError, load_config
    from deploy.run_setup import load_city
    from world.config import FORMATION_PRESETS

    need_file(config_file, "config file")
    try:
        seed_list = parse_seeds(seeds)
    except ValueError as error:
        raise fail(f"--seeds: {error}") from None
    if max(seed_list) >= 1000:
        raise fail(
            f"--seeds: the calibration is tuning and takes seeds < 1000 (seeds >= 1000 are for "
            f"evaluation), got {seeds!r}"
        )
    formations = [f.strip() for f in formation.split(",") if f.strip()]
    bad = [f for f in formations if f not in FORMATION_PRESETS]
    if bad or not formations or len(set(formations)) != len(formations):
        raise fail(
            f"--formation must list distinct formations of {', '.join(FORMATION_PRESETS)}, got "
            f"{formation!r}"
        )
    try:
        # the captures run no filter, and this is the command that makes the view calibration:
        # "off" spares every capture's warning that the card lacks one
        base = load_config(config_file).replace(
            steps=steps,
            model_path=str(model),
            **{"agent.filter.measurement.view_calibration": "off"},
        )
        if map_path is not None:
            base = base.replace(map_path=str(map_path))
        probs, labels = [], []
        for data in _capture_runs(base, formations, seed_list):
            probs.append(data["probs"].reshape(-1, data["probs"].shape[-1]))
            labels.append(data["labels"].reshape(-1))
        classifier = LandmarkClassifier.load(model, load_city(base))
        record = view_calibration_record(
            np.concatenate(probs), np.concatenate(labels), classifier.class_names
        )
    except (ConfigError, ValueError) as error:
        raise fail(str(error)) from None
    record.update({"seeds": seeds, "formations": formations, "steps": steps})
    card = dict(classifier.card)
    card["view_calibration"] = record
    path = card_path(model)
    path.write_text(json.dumps(card, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    console.print(
        f"view calibration -> {path}: {record['n']} views, NLL {record['nll_before']:.3f} -> "
        f"{record['nll_after']:.3f}; empty views read as a landmark "
        f"{record['none_read_as_landmark']:.3f}, landmark views read as none "
        f"{record['landmark_read_as_none']:.3f}"
    )


@app.command("calibrate-fusion")
def calibrate_fusion(
    model: Annotated[
        Path,
        typer.Option(
            exists=True, dir_okay=False, help="Model weights (.pt); its card (.json) is updated."
        ),
    ],
    seeds: FitSeedsOption = "0-11",
    formation: FormationsOption = "line,spread,split",
    steps: RunStepsOption = 400,
    config_file: RunConfigOption = None,
    map_path: MapOption = None,
) -> None:
    """Fit the fused vector's calibration (the neighbour exponent and the fused exponent of WNBC,
    agent/fusion.py) by the mean log-likelihood of the filter's expected measurement (near misses
    included) over the robots' own views of simulated runs, for the vectors the run config fuses
    (view calibration or not); store it in the model card. The robots use it
    (agent.fusion.calibration = "card")."""
    record = _fit_fusion_record(model, seeds, formation, steps, config_file, map_path)
    card = read_card(model)
    card["fusion_calibration"] = record
    path = card_path(model)
    path.write_text(json.dumps(card, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    console.print(
        f"fusion calibration -> {path}: neighbour exponent {record['neighbour_exponent']:g}, "
        f"fused exponent {record['fused_exponent']:g}; NLL single {record['nll_single']:.3f}, "
        f"fused {record['nll']:.3f} ({record['n_views']} views)"
    )


@app.command("calibrate-near-miss")
def calibrate_near_miss(
    model: Annotated[
        Path | None,
        typer.Option(
            exists=True, dir_okay=False, help="Model weights (.pt) (default: the config's model)."
        ),
    ] = None,
    seeds: FitSeedsOption = "4-7",
    formation: FormationsOption = "line,spread,split",
    steps: RunStepsOption = 400,
    config_file: RunConfigOption = None,
    map_path: MapOption = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Fit the filter's near-miss sensor model (agent.filter.measurement.near_miss_deg and
    near_miss_weight: how the CNN reads an empty axis with a landmark just beside it) by the mean
    log-likelihood of the vector entering the filter over the robots' own views of simulated runs,
    and print the values to set in the run config."""
    from agent.robot import applied_view_calibration
    from deploy.config import ConfigError
    from deploy.run_setup import load_city, load_classifier
    from deploy.sim.view_report import fit_near_miss, near_miss_offsets_rad

    need_file(config_file, "config file")
    seed_list = _tuning_seeds(seeds, "--seeds")
    formations = _formations(formation)
    try:
        base = _run_base(config_file, steps, model, map_path)
        measurement = base.agent.filter.measurement
        classifier = load_classifier(base, load_city(base))  # checks the card against the config
        if not classifier.has_none_class:
            raise ValueError("the near-miss fit needs a model with the 'none' class")
        calibration = applied_view_calibration(classifier, measurement)
        captures = _capture_runs(base, formations, seed_list, near_miss_offsets_rad())
        fit = fit_near_miss(captures, calibration, measurement.likelihood_floor)
    except (ConfigError, ValueError) as error:
        raise fail(str(error)) from None
    if as_json:
        typer.echo(json.dumps({"seeds": seeds, "steps": steps, **fit}))
        return
    table = Table(title=f"near-miss fit: {fit['n_views']} robot views (mean log p~ per view)")
    columns = ("deg", "share of empty", "read as the landmark", "read as none", "weight", "gain")
    for column in columns:
        table.add_column(column, justify="right")
    for deg in sorted({row[0] for row in fit["table"]}):
        rows = [row for row in fit["table"] if row[0] == deg]
        top = max(rows, key=lambda row: row[2])
        table.add_row(
            f"{deg:g}",
            f"{top[3]:.3f}",
            f"{top[4]:.3f}",
            f"{top[5]:.3f}",
            f"{top[1]:g}",
            f"{top[2] - fit['mean_log_p_axis']:+.4f}",
        )
    console.print(table)
    console.print(
        f"best: near_miss_deg = {fit['near_miss_deg']:g}, near_miss_weight = "
        f"{fit['near_miss_weight']:g} (mean log p~ {fit['mean_log_p']:.4f}, the axis alone "
        f"{fit['mean_log_p_axis']:.4f}); set them under \\[agent.filter.measurement] in the run "
        f"config (now {measurement.near_miss_deg:g} / {measurement.near_miss_weight:g})"
    )


def _run_base(config_file: Path | None, steps: int, model: Path | None, map_path: Path | None):
    """The run config of `--config` with `--steps`, and `--model` / `--map` when given."""
    from deploy.config import load_config

    base = load_config(config_file).replace(steps=steps)
    if model is not None:
        base = base.replace(model_path=str(model))
    if map_path is not None:
        base = base.replace(map_path=str(map_path))
    return base


def _capture_runs(base, formations: list[str], seeds: list[int], ray_offsets_rad=None) -> list:
    """`deploy.sim.fusion_replay.capture` of each (formation, seed) run of `base`, with a progress
    bar."""
    from rich.progress import Progress

    from deploy.sim.fusion_replay import capture

    captures = []
    with Progress(console=console, transient=True) as progress:
        task = progress.add_task("capturing views", total=len(formations) * len(seeds))
        for name in formations:
            for seed in seeds:
                run = base.with_formation(name).replace(seed=seed)
                captures.append(capture(run, ray_offsets_rad))
                progress.advance(task)
    return captures


def _fit_fusion_record(
    model: Path,
    seeds: str,
    formation: str,
    steps: int,
    config_file: Path | None,
    map_path: Path | None,
) -> dict:
    from agent.robot import applied_view_calibration
    from deploy.config import ConfigError, load_config
    from deploy.run_setup import load_city, load_classifier
    from deploy.sim.view_report import fit_fusion, near_miss_capture_offsets

    need_file(config_file, "config file")
    seed_list = _tuning_seeds(seeds, "--seeds")
    formations = _formations(formation)
    try:
        base = load_config(config_file).replace(
            steps=steps, model_path=str(model), **{"agent.fusion.calibration": "off"}
        )
        if map_path is not None:
            base = base.replace(map_path=str(map_path))
        # checks the card against the config (a view calibration where it is applied)
        classifier = load_classifier(base, load_city(base))
        measurement = base.agent.filter.measurement
        # the vectors as the robots fuse them
        calibration = applied_view_calibration(classifier, measurement)
        captures = _capture_runs(
            base, formations, seed_list, near_miss_capture_offsets(measurement)
        )
        fit = fit_fusion(captures, base.agent.fusion, calibration, measurement)
    except (ConfigError, ValueError) as error:
        raise fail(str(error)) from None
    return {
        "method": "grid search of (neighbour_exponent, fused_exponent) by the mean log p~ of the "
        "filter's expected measurement (near misses included) at the true pose of the vector "
        "entering the filter over captured views (deploy/sim/view_report.py); nll = minus that",
        "view_calibration": measurement.view_calibration,
        "near_miss": [measurement.near_miss_deg, measurement.near_miss_weight],
        "neighbour_exponent": fit["neighbour_exponent"],
        "fused_exponent": fit["fused_exponent"],
        "nll": fit["nll"],
        "nll_single": fit["nll_single"],
        "n_views": fit["n_views"],
        "seeds": seeds,
        "formations": formations,
        "steps": steps,
    }


@app.command("eval")
def evaluate(
    data: Annotated[
        Path | None,
        typer.Option(
            exists=True, help="Dataset directory (uses test.npz) or a .npz (or give --seeds)."
        ),
    ] = None,
    seeds: Annotated[
        str | None,
        typer.Option(
            help="Instead of a dataset: the robots' own views of simulated runs with these seeds "
            "(per view: empty views, landmark views, near facade edges, ECE; single and fused)."
        ),
    ] = None,
    formation: Annotated[
        str, typer.Option(help="With --seeds: comma-separated formations.")
    ] = "line,spread,split",
    steps: Annotated[int, typer.Option(min=1, help="With --seeds: steps per run.")] = 400,
    config_file: Annotated[
        Path | None,
        typer.Option("--config", help="With --seeds: base RunConfig TOML (map, model, fusion)."),
    ] = None,
    model: Annotated[
        Path | None,
        typer.Option(
            exists=True, dir_okay=False, help="Model weights (.pt) (default: the shipped model)."
        ),
    ] = None,
    map_path: MapOption = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    confusion: Annotated[
        Path | None, typer.Option(help="Write the confusion matrix PNG here (with --data).")
    ] = None,
    labels: Annotated[
        LabelRuleChoice, typer.Option(help="With --seeds: a view's true class. " + LABEL_RULE_HELP)
    ] = LabelRuleChoice.axis,
) -> None:
    """Accuracy, per-class accuracy and confusion matrix of a model on a test set; or, with
    --seeds, how it reads the robots' own views (the vector that enters the filter)."""
    if (data is None) == (seeds is None):
        raise fail("give either --data (a test set) or --seeds (the robots' own views)")
    if seeds is not None:
        _evaluate_views(
            seeds, formation, steps, config_file, model, map_path, as_json, labels.value
        )
        return
    model = default_model_path() if model is None else model
    try:
        classifier = LandmarkClassifier.load(model, load_map_or_default(map_path))
        result = evaluate_classifier(
            classifier, LandmarkDataset.load(resolve_dataset_file(data, "test"))
        )
    except ValueError as error:
        raise fail(str(error)) from None
    if confusion is not None:
        plot_confusion(result, confusion)
    if as_json:
        typer.echo(json.dumps(result.to_dict()))
        return
    table = Table(title=f"{model.name} on {data}")
    table.add_column("class")
    table.add_column("n", justify="right")
    table.add_column("accuracy", justify="right")
    totals = result.confusion.sum(axis=1)
    for i, (name, acc) in enumerate(result.per_class.items()):
        table.add_row(name, str(totals[i]), f"{acc:.3f}")
    console.print(table)
    console.print(
        f"accuracy {result.accuracy:.3f} (n={result.n}); landmarks only "
        f"{result.accuracy_landmarks_only:.3f}; landmark images incl. none "
        f"{result.accuracy_landmark_images:.3f}"
    )
    if confusion is not None:
        console.print(f"confusion matrix -> {confusion}")


_VIEW_ROW_NAMES = {
    "empty_read_as_landmark": "empty views read as a landmark",
    "empty_read_as_landmark_beyond_near_miss": "empty views, no near miss, read as a landmark",
    "near_miss_read_as_landmark": "near misses read as the landmark beside",
    "landmark_right": "landmark views right",
    "landmark_read_as_none": "landmark views read as none",
    "near_edge_right": "near a facade edge, right",
    "away_from_edge_right": "away from edges, right",
    "ece": "expected calibration error",
    "mean_log_p_true": "mean log p(true class)",
    "mean_log_p_expected": "mean log p~(filter's expected measurement)",
}


def _evaluate_views(
    seeds: str,
    formation: str,
    steps: int,
    config_file: Path | None,
    model: Path | None,
    map_path: Path | None,
    as_json: bool,
    label_rule: str,
) -> None:
    from agent.robot import applied_view_calibration
    from deploy.config import ConfigError
    from deploy.run_setup import load_city, load_classifier
    from deploy.sim.view_report import EDGE_WINDOW_DEG, ROWS, view_report

    need_file(config_file, "config file")
    try:
        seed_list = parse_seeds(seeds)
    except ValueError as error:
        raise fail(f"--seeds: {error}") from None
    formations = _formations(formation)
    try:
        base = _run_base(config_file, steps, model, map_path)
        city = load_city(base)
        classifier = load_classifier(base, city)
        if not classifier.has_none_class:
            raise ValueError("the per-view report needs a model with the 'none' class")
        calibration = applied_view_calibration(classifier, base.agent.filter.measurement)
        with console.status(f"capturing {len(formations) * len(seed_list)} runs"):
            report = view_report(
                base, formations, seed_list, calibration, label_rule, classifier.fusion_calibration
            )
    except (ConfigError, ValueError) as error:
        raise fail(str(error)) from None
    if as_json:
        typer.echo(
            json.dumps({"seeds": seeds, "steps": steps, "labels": label_rule, "report": report})
        )
        return
    for name, cell in report.items():
        table = Table(
            title=f"{name}: {cell['n_views']} robot views, labels by the {label_rule} rule "
            f"({cell['empty_share']:.0%} empty, "
            f"{cell['near_edge_share']:.0%} within +-{EDGE_WINDOW_DEG:g} deg of a label change, "
            f"{cell['near_miss_share_of_empty']:.0%} of the empty ones near misses)"
        )
        table.add_column("vector entering the filter")
        table.add_column("single", justify="right")
        table.add_column("fused", justify="right")
        for row in ROWS:
            values = [cell[kind][row] for kind in ("single", "fused")]
            table.add_row(_VIEW_ROW_NAMES[row], *("-" if v is None else f"{v:.3f}" for v in values))
        console.print(table)
