"""Training mechanics on a small drawn dataset: split, early stopping, best checkpoint, seeding,
metrics, refresh while a collector appends, and the refusals."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from models import TrainConfig, TrainingError, TrainResult, regressor_from_training, train
from tests.models.synth import draw, make_info, write_dataset
from vsdata import Dataset, DatasetWriter, load_card

FAST = {"max_epochs": 2, "leaky_contrast": False, "progress": False}


def test_result_records_everything(trained: TrainResult, synth_root: Path) -> None:
    m = trained.metrics
    for key in (
        "val_mse_y",
        "val_rmse_y",
        "val_rmse_mm",
        "val_zero_rmse_mm",
        "train_rmse_mm",
        "best_epoch",
        "epochs",
        "train_images_per_second",
        "gate_threshold_mm",
        "passes_gate",
    ):
        assert key in m, key
    assert m["val_rmse_mm"] > 0 and math.isfinite(m["val_rmse_mm"])
    led = load_card("LED")
    assert m["gate_threshold_mm"] == pytest.approx(led.deploy.gate_fraction * led.clearance * 1e3)
    assert m["passes_gate"] is (m["val_rmse_mm"] < m["gate_threshold_mm"])
    assert len(trained.history) == m["epochs"] == 2
    ds = Dataset.open(synth_root)
    assert trained.dataset["fingerprint"] == ds.fingerprint()
    assert trained.dataset["split_source"] == "stored"
    assert (
        trained.dataset["val"] == ds.splits["val"]
        and trained.dataset["train"] == ds.splits["train"]
    )
    assert (
        trained.card["name"] == "LED"
        and trained.card["fingerprint"] == load_card("LED").fingerprint()
    )
    assert trained.preprocessing.resolution == 32 and trained.preprocessing.n_cameras == 2
    assert trained.config.learning_rate == load_card("LED").training.learning_rate
    # predict-zero baseline on the val insertion: the RMS of the true in-plane error
    ins = ds.insertion(ds.splits["val"][0])
    e = -ins.offsets[:, :2]
    assert m["val_zero_rmse_mm"] == pytest.approx(np.sqrt(np.mean(np.sum(e**2, 1))) * 1e3)


def test_best_checkpoint_is_kept_and_early_stopping_stops(synth_root: Path) -> None:
    result = train(
        synth_root,
        card="LED",
        max_epochs=30,
        patience=2,
        leaky_contrast=False,
        progress=False,
        learning_rate=3e-2,
    )
    losses = [h["val_mse_y"] for h in result.history]
    assert result.metrics["stop_reason"] == "early_stopping"
    assert len(losses) < 30
    best = int(np.argmin(losses))
    assert result.metrics["best_epoch"] == best + 1
    assert len(losses) - 1 - best == 2  # stopped after `patience` epochs without improvement
    assert result.metrics["val_mse_y"] == pytest.approx(losses[best], rel=1e-5)


def test_seeded_runs_repeat(synth_root: Path) -> None:
    a = train(synth_root, card="LED", **FAST)
    b = train(synth_root, card="LED", **FAST)
    c = train(synth_root, card="LED", seed=7, **FAST)
    assert a.metrics["val_rmse_mm"] == b.metrics["val_rmse_mm"]
    assert a.metrics["val_rmse_mm"] != c.metrics["val_rmse_mm"]


def test_no_stored_split_derives_one(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "LED", insertions=5, samples=12, splits=False)
    result = train(root, card="LED", **FAST)
    assert result.dataset["split_source"].startswith("derived")
    assert len(result.dataset["val"]) == 1 and len(result.dataset["train"]) == 4
    assert not set(result.dataset["val"]) & set(result.dataset["train"])


def test_leaky_contrast_is_reported(synth_root: Path) -> None:
    result = train(synth_root, card="LED", max_epochs=2, progress=False)
    m = result.metrics
    assert m["leaky_val_rmse_mm"] > 0 and math.isfinite(m["leaky_val_rmse_mm"])
    assert m["leaky_best_epoch"] >= 1


def test_progress_bar_on_stderr(synth_root: Path, capsys: pytest.CaptureFixture[str]) -> None:
    train(synth_root, card="LED", max_epochs=1, leaky_contrast=False, progress=True)
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "train LED" in captured.err and "epoch=1" in captured.err
    assert "train=" in captured.err and "val=" in captured.err


def test_refresh_picks_up_insertions_appended_while_training(tmp_path: Path) -> None:
    """A collector appends (real writer, real files) while training; later epochs train on it."""
    root = write_dataset(tmp_path / "LED", insertions=4, samples=12)
    before = Dataset.open(root)
    fingerprint = before.fingerprint()
    info = make_info("LED", 32)
    rng = np.random.default_rng(5)

    def collector(record: dict[str, float]) -> bool:
        if record["epoch"] == 1:  # the collector finishes two more insertions meanwhile
            with DatasetWriter.open(root) as writer:
                for k in (10, 11):
                    offsets = rng.uniform(-5e-4, 5e-4, (12, 3))
                    crops = draw(info.labels_from_offsets(offsets), 32, np.zeros(2), rng)
                    writer.add_insertion(
                        f"ins{k:03d}",
                        crops=crops,
                        offsets=offsets,
                        success_tcp=np.zeros(3),
                        attempts=3,
                        source={"k": k},
                    )
        return record["epoch"] >= 3

    result = train(root, card="LED", refresh=True, on_epoch=collector, **{**FAST, "max_epochs": 5})
    assert result.metrics["stop_reason"] == "callback"
    assert result.dataset["appended_during_training"] == ["ins010", "ins011"]
    assert {"ins010", "ins011"} <= set(result.dataset["train"])
    assert [h["train_insertions"] for h in result.history] == [3, 5, 5]
    assert result.dataset["fingerprint"] == fingerprint != result.dataset["fingerprint_after"]
    assert result.metrics["train_samples"] == 5 * 12


def test_without_refresh_the_snapshot_holds(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "LED", insertions=4, samples=12)
    src = write_dataset(tmp_path / "other", insertions=1, samples=12, seed=9)

    def append(record: dict[str, float]) -> None:
        if record["epoch"] == 1:
            ins = Dataset.open(src).insertion("ins000")
            with DatasetWriter.open(root) as writer:
                writer.add_insertion(
                    "late",
                    crops=np.asarray(ins.crops),
                    offsets=np.asarray(ins.offsets),
                    success_tcp=ins.success_tcp,
                    attempts=1,
                    source={},
                )

    result = train(root, card="LED", on_epoch=append, **FAST)
    assert "late" not in result.dataset["train"]
    assert [h["train_insertions"] for h in result.history] == [3, 3]


def test_regressor_from_training_predicts_in_one_call(
    trained: TrainResult, synth_root: Path
) -> None:
    regressor = regressor_from_training(trained)
    crops = np.asarray(Dataset.open(synth_root).insertion("ins000").crops[:4])
    y = regressor(crops)
    assert y.shape == (4, 2) and y.dtype == np.float32
    assert regressor(crops[0]).shape == (2,)
    assert regressor.in_plane_error(crops).shape == (4, 3)


def test_refusals(tmp_path: Path, synth_root: Path) -> None:
    with pytest.raises(TrainingError, match="cannot open the dataset"):
        train(tmp_path / "nothing", card="LED", **FAST)
    with pytest.raises(TrainingError, match="dataset is of component 'LED' but the card is 'PH'"):
        train(synth_root, card="PH", **FAST)
    other = write_dataset(tmp_path / "NOPE", insertions=2, samples=4, component="NOPE")
    with pytest.raises(TrainingError, match=r"no card for component 'NOPE'.*--card"):
        train(other, **FAST)
    one = write_dataset(tmp_path / "one", insertions=1, samples=4, splits=False)
    with pytest.raises(TrainingError, match="at least 2"):
        train(one, card="LED", **FAST)
    with pytest.raises(TrainingError, match="unknown training setting 'epochs'"):
        train(synth_root, card="LED", epochs=3)
    with pytest.raises(TrainingError, match="batch_size must be a positive integer"):
        TrainConfig(batch_size=0)
    with pytest.raises(TrainingError, match="optimizer must be one of"):
        TrainConfig(optimizer="sgd")
    from models import ArchitectureError

    with pytest.raises(ArchitectureError, match="unknown architecture"):
        train(synth_root, card="LED", arch="nope", **FAST)
    broken = tmp_path / "broken"
    shutil.copytree(synth_root, broken)
    (broken / "insertions" / "ins001" / "crops.npy").write_bytes(b"\x93NUMPY")
    with pytest.raises(TrainingError, match="cannot read the dataset"):
        train(broken, card="LED", **FAST)
