"""Landmark classifier: dataset, model file, inference wrapper, training, evaluation CLI."""

from __future__ import annotations

import json
import logging
import re

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from agent.classifier.dataset import LandmarkDataset, ViewpointConfig, make_dataset, split_mask
from agent.classifier.evaluate import evaluate_probabilities
from agent.classifier.inference import (
    LandmarkClassifier,
    default_model_path,
    paper_model_path,
    softmax_float64,
)
from agent.classifier.model import CnnArchitecture, LandmarkCnn, save_model
from agent.classifier.train import TrainConfig, augment_batch, train_classifier
from deploy.config import parse_seeds
from world.city_map import Appearance, Building, CityMap

H, W = 16, 24
COLOURS = np.array([[200, 40, 40], [40, 200, 40], [40, 40, 200], [128, 128, 128]], dtype=float)


def _square(x0: float, y0: float, size: float) -> np.ndarray:
    return np.array([[x0, y0], [x0 + size, y0], [x0 + size, y0 + size], [x0, y0 + size]])


def tiny_city(name: str = "tiny") -> CityMap:
    app = Appearance((150, 60, 60), (30, 30, 60), (80, 50, 20))
    buildings = (
        Building(0, "red", _square(10, 10, 8), 10.0, app),
        Building(1, "green", _square(40, 10, 8), 10.0, app),
        Building(2, "blue", _square(25, 35, 8), 10.0, app),
    )
    return CityMap(name, buildings, (0.0, 0.0, 60.0, 55.0), np.array([[5.0, 5.0], [55.0, 5.0]]))


class FakeRenderer:
    """Ray-casts the optical axis against the facades; the image is the hit building's colour."""

    def __init__(self, city: CityMap, range_m: float = 40.0) -> None:
        self.city, self.range_m = city, range_m

    def labels(self, poses: np.ndarray) -> np.ndarray:
        poses = np.asarray(poses, dtype=float).reshape(-1, 3)
        origin, yaw = poses[:, None, :2], poses[:, 2:3]
        d = np.stack([np.cos(yaw), np.sin(yaw)], axis=-1)  # (N, 1, 2)
        a, e = (
            self.city.facade_start[None],
            self.city.facade_end[None] - self.city.facade_start[None],
        )
        denom = d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]
        rel = a - origin
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (rel[..., 0] * e[..., 1] - rel[..., 1] * e[..., 0]) / denom
            s = (rel[..., 0] * d[..., 1] - rel[..., 1] * d[..., 0]) / denom
        hit = (np.abs(denom) > 1e-12) & (t > 0) & (t <= self.range_m) & (s >= 0) & (s <= 1)
        t = np.where(hit, t, np.inf)
        nearest = t.argmin(axis=1)
        found = np.isfinite(t.min(axis=1))
        return np.where(found, self.city.facade_building[nearest], -1)

    def label(self, pose) -> int:
        return int(self.labels(np.asarray(pose)[None])[0])

    def render(self, pose, rng: np.random.Generator) -> np.ndarray:
        label = self.label(pose)
        image = np.broadcast_to(COLOURS[label], (H, W, 3)) + rng.normal(0.0, 20.0, (H, W, 3))
        return np.clip(image, 0, 255).astype(np.uint8)


FAST = ViewpointConfig(batch_size=256)


@pytest.fixture(scope="module")
def city() -> CityMap:
    return tiny_city()


@pytest.fixture(scope="module")
def datasets(city):
    renderer = FakeRenderer(city)
    return {
        split: make_dataset(city, renderer, 12, 3, split, {"fake": True}, FAST)
        for split in ("train", "test")
    }


@pytest.fixture(scope="module")
def trained(tmp_path_factory, city, datasets):
    result = train_classifier(
        datasets["train"],
        TrainConfig(seed=1, epochs=15, patience=15, channels=(4, 8, 8), hidden=16),
    )
    path = tmp_path_factory.mktemp("model") / "tiny.pt"
    card = {
        "map_id": city.map_id,
        "map_name": city.name,
        "class_names": datasets["train"].class_names,
    }
    save_model(result.model, card, path)
    return path, result


# ---- dataset ----------------------------------------------------------------------------------
def test_dataset_shapes_and_labels_match_renderer(city, datasets):
    data = datasets["train"]
    assert data.images.shape == (12 * 4, H, W, 3) and data.images.dtype == np.uint8
    assert data.class_names == ["red", "green", "blue", "none"]
    assert np.array_equal(np.bincount(data.labels), [12, 12, 12, 12])
    expected = np.where(data.labels == city.n_landmarks, -1, data.labels)
    assert np.array_equal(FakeRenderer(city).labels(data.poses), expected)
    assert city.is_free(data.poses[:, :2]).all()


def test_dataset_reproducible_by_seed(city):
    renderer = FakeRenderer(city)
    a = make_dataset(city, renderer, 5, 11, "train", {}, FAST)
    b = make_dataset(city, renderer, 5, 11, "train", {}, FAST)
    c = make_dataset(city, renderer, 5, 12, "train", {}, FAST)
    assert np.array_equal(a.images, b.images) and np.array_equal(a.poses, b.poses)
    assert np.array_equal(a.labels, b.labels) and a.metadata == b.metadata
    assert not np.array_equal(a.poses, c.poses)


def test_train_test_disjoint(datasets):
    train, test = datasets["train"], datasets["test"]
    assert train.metadata["seed_sequence"] != test.metadata["seed_sequence"]
    gap_m = np.linalg.norm(train.poses[:, None, :2] - test.poses[None, :, :2], axis=-1).min()
    assert gap_m >= 2 * FAST.split_margin_m - 1e-9
    assert (
        split_mask(train.poses, "train", FAST).all()
        and not split_mask(train.poses, "test", FAST).any()
    )


def test_dataset_roundtrip_npz(tmp_path, datasets):
    path = datasets["test"].save(tmp_path / "test.npz")
    loaded = LandmarkDataset.load(path)
    assert np.array_equal(loaded.images, datasets["test"].images)
    assert loaded.metadata == datasets["test"].metadata
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a landmark dataset"):
        LandmarkDataset.load(tmp_path / "bad.npz")


# ---- model, inference -------------------------------------------------------------------------
def test_predict_valid_probability_vectors(trained, city):
    clf = LandmarkClassifier.load(trained[0], city)
    assert clf.n_classes == 4 and clf.has_none_class and clf.map_id == city.map_id
    rng = np.random.default_rng(0)
    for _ in range(5):
        p = clf.predict(rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
        assert p.dtype == np.float64 and p.shape == (4,)
        assert np.all(np.isfinite(p)) and np.all(p >= 0) and abs(p.sum() - 1.0) < 1e-12
    image = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    assert np.array_equal(clf.predict(image), clf.predict(image))  # deterministic
    import cv2

    assert cv2.getNumThreads() == 1


def test_softmax_rejects_non_finite():
    assert np.allclose(softmax_float64(np.array([1000.0, 0.0])), [1.0, 0.0])
    with pytest.raises(ValueError, match="non-finite"):
        softmax_float64(np.array([np.nan, 0.0]))


@pytest.mark.parametrize(
    "image, message",
    [
        (np.zeros((H, W), np.uint8), "shape"),
        (np.zeros((H + 1, W, 3), np.uint8), "shape"),
        (np.zeros((H, W, 3), np.float32), "uint8"),
        (np.zeros((0, W, 3), np.uint8), "empty"),
        ([[1, 2, 3]], "numpy array"),
    ],
)
def test_bad_images_raise(trained, city, image, message):
    clf = LandmarkClassifier.load(trained[0], city)
    with pytest.raises(ValueError, match=message):
        clf.predict(image)


def test_map_mismatch_raises_naming_both_ids(trained):
    other = CityMap("other", tiny_city().buildings[:2], (0.0, 0.0, 60.0, 55.0), np.zeros((2, 2)))
    with pytest.raises(ValueError) as info:
        LandmarkClassifier.load(trained[0], other)
    assert other.map_id in str(info.value) and tiny_city().map_id in str(info.value)


def test_missing_corrupt_or_disagreeing_onnx_raise_naming_the_file(tmp_path, trained, city):
    from agent.classifier.inference import file_sha256

    good_onnx = trained[0].with_suffix(".onnx").read_bytes()
    card = json.loads(trained[0].with_suffix(".json").read_text())
    for name, content in [
        ("truncated", good_onnx[: len(good_onnx) // 2]),
        ("garbage", b"\x00garbage" * 50),
    ]:
        path = tmp_path / f"{name}.pt"
        path.with_suffix(".onnx").write_bytes(content)
        path.with_suffix(".json").write_text(
            json.dumps(
                {**card, "onnx": {**card["onnx"], "sha256": file_sha256(path.with_suffix(".onnx"))}}
            )
        )  # the card vouches for it
        with pytest.raises(
            ValueError, match=f"model file {path.with_suffix('.onnx')} is not a readable ONNX"
        ):
            LandmarkClassifier.load(path, city)
    swapped = tmp_path / "swapped.pt"  # another model's export under this card
    swapped.with_suffix(".onnx").write_bytes(good_onnx + b"\x00")
    swapped.with_suffix(".json").write_text(json.dumps(card))
    with pytest.raises(ValueError, match=r"swapped.onnx does not match its card .*swapped.json"):
        LandmarkClassifier.load(swapped, city)
    no_record = tmp_path / "old.pt"
    no_record.with_suffix(".onnx").write_bytes(good_onnx)
    no_record.with_suffix(".json").write_text(
        json.dumps({k: v for k, v in card.items() if k != "onnx"})
    )
    with pytest.raises(ValueError, match=r"old.json has no 'onnx' record"):
        LandmarkClassifier.load(no_record, city)
    missing = tmp_path / "missing.pt"
    missing.with_suffix(".json").write_text(json.dumps(card))
    with pytest.raises(ValueError, match=r"missing.onnx .*does not exist"):
        LandmarkClassifier.load(missing, city)
    with pytest.raises(ValueError, match="does not exist"):
        LandmarkClassifier.load(tmp_path / "nothing.pt", city)


def test_onnx_card_disagreeing_on_classes_raises(tmp_path, trained, city):
    card = json.loads(trained[0].with_suffix(".json").read_text())
    path = tmp_path / "m.pt"
    path.with_suffix(".onnx").write_bytes(trained[0].with_suffix(".onnx").read_bytes())
    from agent.classifier.dataset import class_names_for

    other = tiny_city_with_extra()
    arch = {**card["architecture"], "n_classes": 5}
    path.with_suffix(".json").write_text(
        json.dumps(
            {
                **card,
                "architecture": arch,
                "map_id": other.map_id,
                "class_names": class_names_for(other),
            }
        )
    )
    with pytest.raises(ValueError, match=r"gives 4 logits .* lists 5 classes: they disagree"):
        LandmarkClassifier.load(path, other)


def tiny_city_with_extra() -> CityMap:
    base = tiny_city()
    app = Appearance((150, 60, 60), (30, 30, 60), (80, 50, 20))
    extra = Building(len(base.buildings), "extra", _square(40, 40, 8), 10.0, app)
    return CityMap(base.name, (*base.buildings, extra), base.bounds, base.route)


def test_wrong_architecture_in_file_raises(tmp_path, city):
    model = LandmarkCnn(
        CnnArchitecture(n_classes=3, height_px=H, width_px=W, channels=(4, 8, 8), hidden=16)
    )
    path = tmp_path / "m.pt"
    save_model(
        model, {"map_id": city.map_id, "class_names": ["red", "green", "blue", "none"]}, path
    )
    with pytest.raises(ValueError, match="classes"):
        LandmarkClassifier.load(path, city)


# ---- training ---------------------------------------------------------------------------------
def test_training_lowers_loss_and_learns(trained, datasets, city):
    history = trained[1].history
    assert history[-1]["train_loss"] < 0.5 * history[0]["train_loss"]
    clf = LandmarkClassifier.load(trained[0], city)
    result = evaluate_probabilities(
        clf.predict_batch(datasets["test"].images), datasets["test"].labels, clf.class_names, True
    )
    assert result.accuracy > 0.9  # colour-coded images are easy


def test_training_deterministic(datasets):
    config = TrainConfig(seed=4, epochs=1, channels=(4, 4, 4), hidden=8, max_steps=3)
    a = train_classifier(datasets["train"], config).model.state_dict()
    b = train_classifier(datasets["train"], config).model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_augment_shift_and_gain():
    images = np.tile(np.arange(W, dtype=np.uint8)[None, None, :, None], (2, H, 1, 3)) * 5
    out = augment_batch(
        images, np.random.default_rng(0), TrainConfig(max_shift_px=0, gain_jitter=0.0)
    )
    assert np.array_equal(out, images)
    shifted = augment_batch(
        images, np.random.default_rng(0), TrainConfig(max_shift_px=3, gain_jitter=0.0)
    )
    assert shifted.shape == images.shape
    columns = shifted[:, 0, :, 0].astype(int)
    steps = np.diff(columns, axis=1)
    assert np.all((steps == 0) | (steps == 5))  # still a shifted copy of the ramp


# ---- evaluation -------------------------------------------------------------------------------
def test_evaluate_known_outcome():
    probs = np.array([[0.9, 0.05, 0.05], [0.2, 0.3, 0.5], [0.1, 0.8, 0.1], [0.1, 0.2, 0.7]])
    labels = np.array([0, 1, 1, 2])
    result = evaluate_probabilities(probs, labels, ["a", "b", "none"], has_none_class=True)
    assert result.accuracy == 0.75
    assert result.accuracy_landmarks_only == 1.0  # sample 1: b beats a once none is dropped
    assert result.accuracy_landmark_images == pytest.approx(2 / 3)
    assert result.per_class == {"a": 1.0, "b": 0.5, "none": 1.0}


def test_eval_cli_json(tmp_path, trained, datasets, city, monkeypatch):
    from deploy.cli import classifier as cli_classifier
    from deploy.cli.app import app

    monkeypatch.setattr(cli_classifier, "load_map_or_default", lambda _path: city)
    datasets["test"].save(tmp_path / "data" / "test.npz")
    png = tmp_path / "confusion.png"
    result = CliRunner().invoke(
        app,
        [
            "classifier",
            "eval",
            "--model",
            str(trained[0]),
            "--data",
            str(tmp_path / "data"),
            "--json",
            "--confusion",
            str(png),
        ],
    )
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert {"accuracy", "per_class", "n", "accuracy_landmarks_only"} <= report.keys()
    assert report["n"] == len(datasets["test"].labels) and set(report["per_class"]) == {
        "red",
        "green",
        "blue",
        "none",
    }
    assert png.stat().st_size > 1000


def test_eval_cli_uses_the_shipped_model_without_model(
    tmp_path, trained, datasets, city, monkeypatch
):
    from deploy.cli import classifier as cli_classifier
    from deploy.cli.app import app

    monkeypatch.setattr(cli_classifier, "load_map_or_default", lambda _path: city)
    # "shipped" for this city
    monkeypatch.setattr(cli_classifier, "default_model_path", lambda: trained[0])
    datasets["test"].save(tmp_path / "data" / "test.npz")
    result = CliRunner().invoke(
        app, ["classifier", "eval", "--data", str(tmp_path / "data"), "--json"]
    )
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)["n"] == len(datasets["test"].labels)


# ---- shipped model ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "path", [default_model_path(), paper_model_path()], ids=["default", "paper"]
)
def test_shipped_models_match_default_map(path):
    from world.default_map import default_city

    card = json.loads(path.with_suffix(".json").read_text())
    city = default_city()
    assert card["map_id"] == city.map_id
    assert path.with_suffix(".onnx").stat().st_size < 2_000_000  # board-class (issue 19)
    assert card["onnx"]["file"] == path.with_suffix(".onnx").name
    clf = LandmarkClassifier.load(path, city)
    assert clf.n_classes == city.n_landmarks + 1 and clf.class_names[:-1] == city.landmark_names
    assert clf.view_calibration is not None  # for view_calibration "card"
    p = clf.predict(np.zeros(clf.image_shape, np.uint8))
    assert np.isfinite(p).all() and abs(p.sum() - 1) < 1e-12


def test_paper_model_is_near_the_papers_accuracy_and_default_is_trained_on_route_views():
    paper = json.loads(paper_model_path().with_suffix(".json").read_text())
    assert 0.70 <= paper["test"]["accuracy_landmarks_only"] <= 0.85
    default = json.loads(default_model_path().with_suffix(".json").read_text())
    assert default["views"] == "route" and default["arch"] == "paper"
    fusion = default["fusion_calibration"]  # chosen on tuning seeds only (< 1000)
    for record in (fusion, fusion["per_view_fit"]):
        assert max(parse_seeds(record["seeds"])) < 1000
    # route views are labelled by their centre column: trained unshifted (estimation.md 8e)
    assert default["train_config"]["max_shift_px"] == 0
    assert paper["train_config"]["max_shift_px"] == 4


def test_shipped_model_refuses_other_camera_settings():
    import dataclasses

    from world.config import CameraConfig
    from world.default_map import default_city

    city = default_city()
    # the camera it was trained for
    LandmarkClassifier.load(default_model_path(), city, camera=CameraConfig())
    other = dataclasses.replace(CameraConfig(), pixel_noise_std=9.0)
    with pytest.raises(ValueError, match=re.escape("pixel_noise_std: model 6.0 vs now 9.0")):
        LandmarkClassifier.load(default_model_path(), city, camera=other)


def test_paper_model_accuracy_on_fresh_test_set_near_paper():
    """The paper's single-robot CNN is right 77 % of the time; ours must be in [0.70, 0.85].

    A fresh test set from a seed never used in training (30 images per class, ~540 images): the
    standard error of the accuracy is ~2 %, so the bounds are widened by ~1 sigma.
    """
    from agent.classifier.evaluate import evaluate_classifier
    from world.camera import CameraRenderer
    from world.config import CameraConfig
    from world.default_map import default_city

    city = default_city()
    clf = LandmarkClassifier.load(paper_model_path(), city, camera=CameraConfig())
    data = make_dataset(city, CameraRenderer(city, CameraConfig()), 30, 987_654, "test", {})
    metrics = evaluate_classifier(clf, data)
    assert 0.68 <= metrics.accuracy_landmarks_only <= 0.87, metrics.accuracy_landmarks_only


# ---- calibration (temperature scaling) ---------------------------------------------------------
def test_fit_temperature_recovers_known_temperature():
    from agent.classifier.calibration import fit_temperature, negative_log_likelihood

    rng = np.random.default_rng(5)
    logits = rng.normal(0.0, 3.0, (4000, 6))
    true_t = 2.0  # labels drawn from softmax(logits / 2)
    probs = softmax_float64(logits / true_t)
    labels = (probs.cumsum(axis=1) > rng.uniform(size=(4000, 1))).argmax(axis=1)
    fitted = fit_temperature(logits, labels)
    assert fitted == pytest.approx(true_t, rel=0.1)
    assert negative_log_likelihood(logits, labels, fitted) < negative_log_likelihood(
        logits, labels, 1.0
    )


def test_expected_calibration_error_by_hand():
    from agent.classifier.calibration import expected_calibration_error

    # 4 bins: (0.75, 1] holds 0.9, 0.9 (one right): |0.5 - 0.9| * 2/4; (0.5, 0.75] holds 0.6, 0.6
    # (both right): 0.4 * 2/4
    probs = np.array([[0.9, 0.1], [0.9, 0.1], [0.6, 0.4], [0.4, 0.6]])
    labels = np.array([0, 1, 0, 1])
    assert expected_calibration_error(probs, labels, n_bins=4) == pytest.approx(
        0.5 * 0.4 + 0.5 * 0.4
    )
    # acc 0.75, conf 0.75
    assert expected_calibration_error(probs, labels, n_bins=1) == pytest.approx(0.0)
    with pytest.raises(ValueError, match="labels"):
        expected_calibration_error(probs, np.array([0, 1, 2, 0]))


def test_card_temperature_applied_in_predict(tmp_path, trained, city):
    from agent.classifier.card import card_path

    path, _ = trained
    card = json.loads(card_path(path).read_text())
    plain = LandmarkClassifier.load(path, city)
    image = np.random.default_rng(2).integers(0, 256, (H, W, 3), dtype=np.uint8)
    logits = plain.logits_batch(image[None])[0]
    assert plain.temperature == 1.0 and plain.predict(image) == pytest.approx(
        softmax_float64(logits)
    )
    for temperature, ok in ((2.5, True), (0.0, False), ("hot", False)):
        copy = tmp_path / f"t{temperature}.pt"
        copy.with_suffix(".onnx").write_bytes(path.with_suffix(".onnx").read_bytes())
        card_path(copy).write_text(
            json.dumps({**card, "calibration": {"temperature": temperature}})
        )
        if ok:
            hot = LandmarkClassifier.load(copy, city)
            assert hot.predict(image) == pytest.approx(softmax_float64(logits / 2.5))
        else:
            with pytest.raises(ValueError, match="temperature"):
                LandmarkClassifier.load(copy, city)


# ---- view calibration (the vector as a likelihood on the robots' own views) ---------------------
def _bayes_vectors(rng, shares, n, bias=None):
    """Labels with `shares`, 1-D Gaussian observations (class means 0, 2, 4, ...), and their
    uniform-prior posteriors (the exact likelihood vector), optionally times per-class `bias`."""
    labels = rng.choice(len(shares), n, p=shares)
    x = rng.normal(2.0 * labels, 1.0)
    log_like = -0.5 * (x[:, None] - 2.0 * np.arange(len(shares))) ** 2
    if bias is not None:
        log_like = log_like + np.log(bias)
    return softmax_float64(log_like), labels


def test_view_weights_are_flat_for_exact_likelihoods_and_undo_a_known_bias():
    from agent.classifier.calibration import fit_view_log_weights

    rng = np.random.default_rng(11)
    shares = np.array([0.15, 0.15, 0.7])  # the last class dominates, as "none" on the routes
    probs, labels = _bayes_vectors(rng, shares, 20000)
    log_w, report = fit_view_log_weights(probs, labels)
    assert np.abs(log_w).max() < 0.08  # exact likelihoods: nothing to correct
    assert report["nll_after"] < report["nll_before"]  # the offsets learn the class shares
    bias = np.array([4.0, 1.0, 0.5])  # a CNN that over-reports class 0 and under-reports class 2
    probs, labels = _bayes_vectors(rng, shares, 20000, bias)
    log_w, _ = fit_view_log_weights(probs, labels)
    want = -np.log(bias) - np.mean(-np.log(bias))
    assert log_w == pytest.approx(want, abs=0.1)
    with pytest.raises(ValueError, match="probability vectors"):
        fit_view_log_weights(probs * 2.0, labels)


def test_view_calibration_record_maps_empty_views_to_none():
    from agent.classifier.calibration import view_calibration_record

    probs = np.array([[0.7, 0.1, 0.2], [0.2, 0.2, 0.6], [0.1, 0.8, 0.1], [0.6, 0.2, 0.2]])
    record = view_calibration_record(probs, np.array([-1, -1, 1, 0]), ["a", "b", "none"])
    assert record["none_read_as_landmark"] == 0.5 and record["landmark_accuracy"] == 1.0
    assert len(record["class_log_weights"]) == 3
    assert record["class_log_weights"][0] < record["class_log_weights"][2]  # a reads empty views


def test_card_view_calibration_loaded_and_checked(tmp_path, trained, city):
    from agent.classifier.card import card_path

    path, _ = trained
    card = json.loads(card_path(path).read_text())
    assert LandmarkClassifier.load(path, city).view_calibration is None
    n = len(card["class_names"])
    shares = [1.0 / n] * n
    for record, ok in (
        ({"offsets": [0.5] + [0.0] * (n - 1), "class_shares": shares}, True),
        ({"class_log_weights": [0.5] + [0.0] * (n - 1), "class_shares": shares}, True),
        ({"offsets": [0.0] * (n - 1), "class_shares": shares}, False),
        ({"offsets": [0.0] * n, "class_shares": [0.0] * n}, False),
        ({"offsets": [float("nan")] + [0.0] * (n - 1), "class_shares": shares}, False),
        ({"offsets": [30.0] + [0.0] * (n - 1), "class_shares": shares}, False),
        ({"offsets": "heavy", "class_shares": shares}, False),
        ({"offsets": [0.0] * n}, False),
    ):
        copy = tmp_path / f"w{len(str(record))}{ok}.pt"
        copy.with_suffix(".onnx").write_bytes(path.with_suffix(".onnx").read_bytes())
        card_path(copy).write_text(json.dumps({**card, "view_calibration": record}))
        if ok:
            calibration = LandmarkClassifier.load(copy, city).view_calibration
            # uniform shares: the old record's log w and the offsets b agree
            assert calibration.offsets - calibration.offsets.mean() == pytest.approx(
                np.array([0.5] + [0.0] * (n - 1)) - 0.5 / n
            )
            q = calibration.posterior(np.full(n, 1.0 / n))
            assert q[0] == pytest.approx(np.exp(0.5) / (np.exp(0.5) + n - 1))
        else:
            with pytest.raises(ValueError, match="view_calibration"):
                LandmarkClassifier.load(copy, city)


def test_shipped_models_are_calibrated():
    calibration = json.loads(paper_model_path().with_suffix(".json").read_text())["calibration"]
    assert 1.0 < calibration["temperature"] < 3.0
    assert calibration["test"]["ece_after"] < calibration["test"]["ece_before"]
    # the default's temperature is fitted on held-out route views (dataset seeds it never saw)
    calibration = json.loads(default_model_path().with_suffix(".json").read_text())["calibration"]
    assert 1.0 < calibration["temperature"] < 3.0
    assert calibration["validation"]["ece_after"] < calibration["validation"]["ece_before"]


def test_onnx_probabilities_equal_torch_on_rendered_images():
    """The shipped ONNX export (cv2.dnn) against the torch weights it was exported from."""
    from agent.classifier.model import load_model
    from world.camera import CameraRenderer
    from world.config import CameraConfig
    from world.default_map import default_city

    city = default_city()
    onnx = LandmarkClassifier.load(default_model_path(), city, camera=CameraConfig())
    reference = LandmarkClassifier.from_torch(load_model(default_model_path())[0], onnx.card)
    images = make_dataset(city, CameraRenderer(city, CameraConfig()), 4, 4242, "test", {}).images
    got, want = onnx.predict_batch(images), reference.predict_batch(images)
    assert np.abs(got - want).max() <= 1e-5
    assert np.array_equal(got.argmax(axis=1), want.argmax(axis=1))


def test_agent_process_never_imports_torch(tmp_path):
    """What `swarm run` starts for each robot (deploy.runtime.agent_process + its classifier and
    pipeline)."""
    import subprocess
    import sys

    code = (
        "import sys; import deploy.runtime.agent_process; from deploy.config import RunConfig; "
        "from deploy.run_setup import load_city, load_classifier; "
        "from agent.robot import RobotPipeline; "
        "config = RunConfig(); city = load_city(config); "
        "classifier = load_classifier(config, city); "
        "print(sorted(m for m in sys.modules "
        "if m.split('.')[0] in ('torch', 'numba', 'onnx', 'llvmlite')))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == "[]"


def test_calibrate_views_writes_the_card_and_the_model_uses_it(tmp_path, model_path):
    from typer.testing import CliRunner

    from agent.classifier.card import card_path
    from deploy.cli.app import app
    from world.default_map import default_city

    copy = tmp_path / "m.pt"
    for suffix in (".pt", ".onnx", ".json"):
        copy.with_suffix(suffix).write_bytes(model_path.with_suffix(suffix).read_bytes())
    args = ["classifier", "calibrate-views", "--model", str(copy), "--seeds", "3,4"]
    result = CliRunner().invoke(app, [*args, "--formation", "line", "--steps", "3"])
    assert result.exit_code == 0, result.output
    record = json.loads(card_path(copy).read_text())["view_calibration"]
    assert record["n"] == 2 * 3 * 5 and record["seeds"] == "3,4" and record["steps"] == 3
    assert record["formations"] == ["line"]
    calibration = LandmarkClassifier.load(copy, default_city()).view_calibration
    assert calibration.offsets == pytest.approx(record["offsets"])
    assert calibration.class_shares == pytest.approx(record["class_shares"])
    log_w = calibration.offsets - calibration.log_prior  # the record's weight of the vector
    assert log_w - log_w.mean() == pytest.approx(record["class_log_weights"])


def _copy_without_view_calibration(model_path, copy):
    """A copy of the model (weights, ONNX, card) whose card has no view calibration."""
    from agent.classifier.card import card_path

    for suffix in (".pt", ".onnx"):
        copy.with_suffix(suffix).write_bytes(model_path.with_suffix(suffix).read_bytes())
    card = json.loads(card_path(model_path).read_text())
    card.pop("view_calibration", None)
    card_path(copy).write_text(json.dumps(card))
    return copy


def test_calibrate_views_of_a_card_without_one_warns_about_nothing(tmp_path, model_path, caplog):
    from typer.testing import CliRunner

    from agent.classifier.card import card_path
    from deploy.cli.app import app

    copy = _copy_without_view_calibration(model_path, tmp_path / "m.pt")
    args = ["classifier", "calibrate-views", "--model", str(copy), "--seeds", "3,4"]
    with caplog.at_level(logging.WARNING):
        result = CliRunner().invoke(app, [*args, "--formation", "line", "--steps", "2"])
    assert result.exit_code == 0, result.output
    assert "view_calibration" in json.loads(card_path(copy).read_text())
    assert not [r for r in caplog.records if "no view calibration" in r.getMessage()]


def test_a_card_without_view_calibration_runs_by_default_and_card_asks_for_one(
    tmp_path, model_path
):
    """The default takes the CNN's vector as it is (view_calibration "off"), so a card without a
    view calibration loads; "card" with such a card is one error naming the card and the fix."""
    from agent.classifier.card import card_path
    from deploy.config import ConfigError, RunConfig
    from deploy.run_setup import load_city, load_classifier

    copy = _copy_without_view_calibration(model_path, tmp_path / "m.pt")
    config = RunConfig().replace(model_path=str(copy))
    assert config.agent.filter.measurement.view_calibration == "off"
    city = load_city(config)
    assert load_classifier(config, city).view_calibration is None
    with pytest.raises(ConfigError, match="no view calibration") as error:
        load_classifier(
            config.replace(**{"agent.filter.measurement.view_calibration": "card"}), city
        )
    message = str(error.value)
    assert str(card_path(copy)) in message and "calibrate-views" in message
    assert "\n" not in message
