"""Training mechanics on a small drawn dataset: split, early stopping, best checkpoint, seeding,
metrics, refresh while a collector appends, and the refusals."""

from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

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
        "test_rmse_mm",
        "test_zero_rmse_mm",
        "test_samples",
    ):
        assert key in m, key
    assert m["val_rmse_mm"] > 0 and math.isfinite(m["val_rmse_mm"])
    # LED: hole 0.8 mm, pins 0.5 mm, gate 0.25 x clearance = 0.075 mm
    assert m["gate_threshold_mm"] == pytest.approx(0.075)
    # two epochs on drawn crops learn next to nothing: the test error stays near the
    # predict-zero baseline (offsets uniform in a 1 mm disc: RMS ~0.6 mm), far above 0.075
    assert m["test_rmse_mm"] > 0.3 and m["test_zero_rmse_mm"] > 0.3
    assert m["passes_gate"] is False and trained.passes_gate is False
    assert m["gate_split"] == "test" and "gate_note" not in m
    assert len(trained.history) == m["epochs"] == 2
    # the test insertions are evaluated once, after training: no epoch records them
    assert not any(k.startswith("test") for h in trained.history for k in h)
    ds = Dataset.open(synth_root)
    assert trained.dataset["fingerprint"] == ds.fingerprint()
    assert trained.dataset["split_source"] == "stored"
    assert (
        trained.dataset["val"] == ds.splits["val"] == ["ins000"]
        and trained.dataset["test"] == ds.splits["test"] == ["ins001"]
        and trained.dataset["train"] == ds.splits["train"]
    )
    assert m["val_samples"] == m["test_samples"] == 40 and m["train_samples"] == 160
    assert (
        trained.card["name"] == "LED"
        and trained.card["fingerprint"] == load_card("LED").fingerprint()
    )
    assert trained.preprocessing.resolution == 32 and trained.preprocessing.n_cameras == 2
    assert trained.config.learning_rate == load_card("LED").training.learning_rate
    # predict-zero baseline on the val and the test insertion: the RMS of the true in-plane error
    for split in ("val", "test"):
        ins = ds.insertion(ds.splits[split][0])
        e = -ins.offsets[:, :2]
        expected = np.sqrt(np.mean(np.sum(e**2, 1))) * 1e3
        assert m[f"{split}_zero_rmse_mm"] == pytest.approx(expected)


def test_passes_gate_is_the_test_figure_below_the_threshold(trained: TrainResult) -> None:
    """Constructed figures against LED's 0.075 mm gate: the val figure never decides."""
    cases = [
        ({"val_rmse_mm": 0.01, "test_rmse_mm": 0.2}, False),
        ({"val_rmse_mm": 0.2, "test_rmse_mm": 0.01}, True),
        ({"val_rmse_mm": 0.01, "test_rmse_mm": 0.0751}, False),  # just above
        ({"val_rmse_mm": 0.01, "test_rmse_mm": 0.0749}, True),  # just below
        ({"val_rmse_mm": 0.01, "test_rmse_mm": float("nan")}, False),
        ({"val_rmse_mm": 0.01}, False),  # no test split
    ]
    base = {k: v for k, v in trained.metrics.items() if k != "test_rmse_mm"}
    for figures, expected in cases:
        result = dataclasses.replace(trained, metrics={**base, **figures})
        assert result.passes_gate is expected, figures


def test_the_test_split_steers_nothing(tmp_path: Path) -> None:
    """Training with a test insertion equals training without it; only the test figure differs."""
    with_test = write_dataset(tmp_path / "a" / "LED", insertions=6, samples=24)
    without = tmp_path / "b" / "LED"
    shutil.copytree(with_test, without)
    ds = Dataset.open(with_test)
    with DatasetWriter.open(without) as writer:
        writer.set_splits({"train": ds.splits["train"], "val": ds.splits["val"]})
    a = train(with_test, card="LED", max_epochs=3, leaky_contrast=False, progress=False)
    b = train(without, card="LED", max_epochs=3, leaky_contrast=False, progress=False)
    assert a.dataset["test"] == ["ins001"] and b.dataset["test"] == []
    strip = ("seconds",)
    assert [{k: v for k, v in h.items() if k not in strip} for h in a.history] == [
        {k: v for k, v in h.items() if k not in strip} for h in b.history
    ]
    assert a.metrics["best_epoch"] == b.metrics["best_epoch"]
    assert a.metrics["val_rmse_mm"] == b.metrics["val_rmse_mm"]
    assert "test_rmse_mm" in a.metrics and "test_rmse_mm" not in b.metrics
    assert b.metrics["passes_gate"] is False and b.metrics["gate_split"] is None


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


def test_the_learning_rate_warms_up_then_follows_its_schedule(synth_root: Path) -> None:
    """``warmup_epochs`` ramps the rate linearly from 0; the history records it per epoch."""
    kw = {**FAST, "max_epochs": 4, "learning_rate": 2e-3}
    warm = train(synth_root, card="LED", schedule="constant", warmup_epochs=2, **kw)
    rates = [h["learning_rate"] for h in warm.history]
    assert rates == pytest.approx([1e-3, 2e-3, 2e-3, 2e-3])  # each epoch's last step
    cosine = train(synth_root, card="LED", **kw)
    assert [h["learning_rate"] for h in cosine.history] == sorted(
        (h["learning_rate"] for h in cosine.history), reverse=True
    )
    assert cosine.history[0]["learning_rate"] < 2e-3 and cosine.config.warmup_epochs == 0
    with pytest.raises(TrainingError, match="warmup_epochs must be >= 0"):
        TrainConfig(warmup_epochs=-1)


def test_seeded_runs_repeat(synth_root: Path) -> None:
    """The seed fixes the whole run, the initial weights included, whatever state torch's
    global generator is in (torch seeds it at random in every process)."""
    torch.manual_seed(1)
    a = train(synth_root, card="LED", **FAST)
    torch.manual_seed(2)
    b = train(synth_root, card="LED", **FAST)
    c = train(synth_root, card="LED", seed=7, **FAST)
    assert a.metrics["val_rmse_mm"] == b.metrics["val_rmse_mm"]
    assert a.metrics["val_rmse_mm"] != c.metrics["val_rmse_mm"]
    for p, q in zip(a.model.parameters(), b.model.parameters(), strict=True):
        assert torch.equal(p, q)


def test_no_stored_split_derives_one(tmp_path: Path) -> None:
    root = write_dataset(tmp_path / "LED", insertions=5, samples=12, splits=False)
    result = train(root, card="LED", **FAST)
    assert result.dataset["split_source"].startswith("derived")
    fractions = load_card("LED").training
    assert f"test_fraction={fractions.test_fraction}" in result.dataset["split_source"]
    # the card's fractions (0.2, 0.15) of 5: val round(1.0) = 1, test max(1, round(0.75)) = 1
    assert len(result.dataset["val"]) == 1 and len(result.dataset["test"]) == 1
    assert len(result.dataset["train"]) == 3
    parts = [set(result.dataset[k]) for k in ("train", "val", "test")]
    assert set.union(*parts) == set(Dataset.open(root).insertion_ids)
    assert sum(map(len, parts)) == 5  # disjoint
    assert result.metrics["gate_split"] == "test" and result.metrics["test_samples"] == 12
    # test_fraction 0: no test split, so no gate figure
    none = train(root, card="LED", test_fraction=0.0, **FAST)
    assert none.dataset["test"] == [] and len(none.dataset["train"]) == 4
    assert none.metrics["passes_gate"] is False and "no test figure" in none.metrics["gate_note"]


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
    # 4 stored: ins000 val, ins001 test, 2 train; then 2 more train
    assert [h["train_insertions"] for h in result.history] == [2, 4, 4]
    assert result.dataset["fingerprint"] == fingerprint != result.dataset["fingerprint_after"]
    assert result.metrics["train_samples"] == 4 * 12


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
    assert [h["train_insertions"] for h in result.history] == [2, 2]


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
    with pytest.raises(TrainingError, match=r"at least 2 \(train and val\)"):
        train(one, card="LED", test_fraction=0.0, **FAST)
    two = write_dataset(tmp_path / "two", insertions=2, samples=4, splits=False)
    with pytest.raises(
        TrainingError, match=r"2 insertion\(s\); .* at least 3 \(train, val and test"
    ):
        train(two, card="LED", **FAST)
    with pytest.raises(TrainingError, match="test_fraction must lie in"):
        TrainConfig(test_fraction=1.0)
    with pytest.raises(TrainingError, match=r"val_fraction \+ test_fraction must stay below 1"):
        TrainConfig(val_fraction=0.6, test_fraction=0.4)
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
