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
    training_validation_indices,
    view_calibration_record,
)
from agent.classifier.card import card_path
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

app = typer.Typer(no_args_is_help=True, rich_markup_mode=None)
console = Console()


class SplitChoice(StrEnum):
    train = "train"
    test = "test"
    both = "both"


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


@app.command()
def dataset(
    out: Annotated[Path, typer.Option(help="Output directory (train.npz / test.npz).")],
    map_path: MapOption = None,
    per_class: Annotated[
        int, typer.Option(min=1, help="Images per class (landmarks and none).")
    ] = 80,
    seed: Annotated[int, typer.Option(min=0)] = 0,
    split: Annotated[
        SplitChoice, typer.Option(help="Which split(s) to render.")
    ] = SplitChoice.both,
) -> None:
    """Render a landmark dataset from the camera model."""
    # lazy import: loads cv2 only when this command runs (swarm start-up time)
    from world.camera import CameraRenderer

    city = load_map_or_default(map_path)
    if out.exists() and not out.is_dir():
        raise fail(f"{out}: --out must be a directory (train.npz / test.npz go there), got a file")
    camera_config = WorldConfig().camera
    renderer = CameraRenderer(city, camera_config)
    splits = ["train", "test"] if split is SplitChoice.both else [split.value]
    for name in splits:
        start = time.perf_counter()
        with console.status(
            f"rendering {name} split ({per_class} x {city.n_landmarks + 1} classes)"
        ):
            data = make_dataset(
                city, renderer, per_class, seed, name, _camera_summary(camera_config)
            )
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
) -> None:
    """Train the CNN (early stopping on a validation split) and save weights + model card."""
    from rich.progress import Progress

    # lazy import: loads torch only when this command runs (swarm start-up time)
    from agent.classifier.model import save_model
    from agent.classifier.train import TrainConfig, train_classifier

    try:
        train_set = LandmarkDataset.load(resolve_dataset_file(data, "train"))
    except ValueError as error:  # no train.npz in the folder, not a dataset file
        raise fail(str(error)) from None
    if map_path is not None:
        city = load_map_or_default(map_path)
        if train_set.metadata.get("map_id") != city.map_id:
            raise fail(
                f"{data}: dataset was rendered from map {train_set.metadata.get('map_name')!r} "
                f"(map_id {train_set.metadata.get('map_id')}), not {map_path} (map_id "
                f"{city.map_id})"
            )
    config = TrainConfig(seed=seed, epochs=epochs, patience=patience)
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
        "viewpoints": meta["viewpoints"],
    }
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
    formation: Annotated[
        str, typer.Option(help="Comma-separated formations: line, spread, split.")
    ] = "line,spread,split",
    steps: Annotated[int, typer.Option(min=1, help="Time steps per run.")] = 400,
    config_file: Annotated[
        Path | None,
        typer.Option("--config", help="Base RunConfig TOML file (map, camera, robots)."),
    ] = None,
    map_path: MapOption = None,
) -> None:
    """Fit the view calibration: per-class weights for the CNN's mistakes on the robots' own views
    (most views show no landmark, and the CNN reads some of them as one), from simulated runs
    whose true labels the world knows; store it in the model card. The measurement model uses it
    (agent.filter.measurement.view_calibration = "card")."""
    from deploy.config import ConfigError, load_config
    from deploy.run_setup import load_city
    from deploy.sim.fusion_replay import capture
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
        from rich.progress import Progress

        probs, labels = [], []
        with Progress(console=console, transient=True) as progress:
            task = progress.add_task("capturing views", total=len(formations) * len(seed_list))
            for name in formations:
                for seed in seed_list:
                    data = capture(base.with_formation(name).replace(seed=seed))
                    probs.append(data["probs"].reshape(-1, data["probs"].shape[-1]))
                    labels.append(data["labels"].reshape(-1))
                    progress.advance(task)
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


@app.command("eval")
def evaluate(
    data: Annotated[
        Path, typer.Option(exists=True, help="Dataset directory (uses test.npz) or a .npz.")
    ],
    model: Annotated[
        Path | None,
        typer.Option(
            exists=True, dir_okay=False, help="Model weights (.pt) (default: the shipped model)."
        ),
    ] = None,
    map_path: MapOption = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    confusion: Annotated[
        Path | None, typer.Option(help="Write the confusion matrix PNG here.")
    ] = None,
) -> None:
    """Accuracy, per-class accuracy and confusion matrix of a model on a test set."""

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
