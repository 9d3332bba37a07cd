"""Perturbations in training (training crops only, seeded, recorded) and ``vszoo eval``."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import torch

from models import Registry, train
from models._data import load_samples
from models._metrics import evaluate, predict_images
from models.training import TrainConfig
from tests.models.conftest import LED_CARD
from tests.models.synth import write_dataset
from tests.models.test_cli import one_error_line, vszoo
from vsdata import Dataset, PerturbSettings, load_card

SPEC = "glow,patch:0.2,noise:8"


def _card_with_perturb(folder: Path, section: str) -> Path:
    text = re.sub(r"(\[training\.augment\])", section + r"\n\1", LED_CARD.read_text(), count=1)
    path = folder / "LED.toml"
    path.write_text(text)
    return path


def test_config_from_card_and_overrides(tmp_path: Path) -> None:
    card = load_card(_card_with_perturb(tmp_path, f'[training.perturb]\nspec = "{SPEC}"'))
    cfg = TrainConfig.from_card(card)
    assert cfg.perturb == PerturbSettings.parse(SPEC)
    assert cfg.to_dict()["perturb"] == {"spec": "glow:1,patch:0.2,noise:8", "share": 0.5,
                                        "photos": "train"}  # fmt: skip
    assert TrainConfig.from_card(card, perturb=False).perturb is None  # --no-perturb
    other = PerturbSettings.parse("blur:2", share=1.0)
    assert TrainConfig.from_card(card, perturb=other).perturb == other
    assert TrainConfig.from_card(load_card("LED")).to_dict()["perturb"] is None


def _weights(result: object) -> torch.Tensor:
    return torch.cat([p.detach().flatten() for p in result.model.parameters()])  # type: ignore[attr-defined]


def test_training_perturbs_training_crops_only_and_is_seeded(synth_root: Path) -> None:
    settings = PerturbSettings.parse(SPEC, share=1.0)
    kw = {"card": "LED", "max_epochs": 1, "leaky_contrast": False, "progress": False}
    runs = []
    for perturb in (settings, settings, None):
        runs.append(train(synth_root, perturb=perturb, **kw))  # type: ignore[arg-type]
    a, b, plain = runs
    assert torch.equal(_weights(a), _weights(b))  # the same seed, the same perturbations
    assert not torch.allclose(_weights(a), _weights(plain))  # they did reach the training crops
    # the recorded val and test figures are those of the clean crops: nothing else is perturbed
    dataset = Dataset.open(synth_root)
    for split in ("val", "test"):
        samples = load_samples(dataset, a.dataset[split])
        clean = evaluate(predict_images(a.model, samples.crops), samples, dataset.info)
        assert a.metrics[f"{split}_rmse_mm"] == pytest.approx(clean["rmse_mm"], rel=1e-6)
    assert a.config.perturb == settings


@pytest.fixture(scope="module")
def perturbed_zoo(tmp_path_factory: pytest.TempPathFactory, synth_root: Path) -> Path:
    """A registry with LED/1 trained through the CLI with perturbations."""
    root = tmp_path_factory.mktemp("pzoo") / "zoo"
    proc = vszoo(
        "train", "--data", str(synth_root), "--registry", str(root), "--epochs", "2",
        "--no-leaky-contrast", "--quiet", "--json", "--perturb", "glow,patch:0.2",
        "--perturb", "noise:8", "--perturb-share", "0.25",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return root


def test_training_perturbations_are_recorded(perturbed_zoo: Path) -> None:
    meta = Registry(perturbed_zoo).metadata("LED/1")
    assert meta["training"]["perturb"] == {
        "spec": "glow:1,patch:0.2,noise:8",
        "share": 0.25,
        "photos": "train",
    }
    card = (perturbed_zoo / "LED" / "1" / "MODEL_CARD.md").read_text()
    assert "- perturbations: `glow:1,patch:0.2,noise:8`, each on a training crop with" in card


def test_eval_clean_and_perturbed(perturbed_zoo: Path, synth_root: Path) -> None:
    args = ["eval", "LED/1", "--data", str(synth_root), "--registry", str(perturbed_zoo)]
    proc = vszoo(*args, "--perturb", "glow,patch:0.1", "--perturb", "glow+patch:0.1+noise:5",
                 "--json")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["split"] == "test" and report["insertions"] == [
        "ins001"
    ]  # n_val = 1: ins000 validates
    assert report["samples"] == 40 and report["photos"]["set"] == "eval"
    names = [r["perturbation"] for r in report["rows"]]
    assert names == ["clean", "glow:1", "patch:0.1", "glow:1+patch:0.1+noise:5"]
    meta = Registry(perturbed_zoo).metadata("LED/1")
    clean = report["rows"][0]
    # the clean row is the gate's test figure: the same least squares over the cameras
    assert clean["rmse_mm"] == pytest.approx(meta["metrics"]["test_rmse_mm"], rel=1e-4)
    assert clean["p95_mm"] == pytest.approx(meta["metrics"]["test_p95_mm"], rel=1e-4)
    for row in report["rows"]:
        assert 0.0 <= row["beyond_half_clearance"] <= 1.0 and row["p95_mm"] > 0
    assert report["rows"][2]["covered"] == pytest.approx(0.1, abs=0.005)
    assert len({r["rmse_mm"] for r in report["rows"]}) == 4  # each perturbation changes y
    half = report["half_clearance_mm"] / 1e3
    assert half == pytest.approx(load_card("LED").clearance / 2)
    # seeded per item: the same figures again, and an item's figures do not depend on the others
    again = json.loads(vszoo(*args, "--perturb", "patch:0.1", "--json").stdout)
    assert again["rows"][1] == report["rows"][2]
    text = vszoo(*args, "--perturb", "noise:5", "--split", "val")
    assert text.returncode == 0, text.stderr
    assert "val split, 1 insertions, 40 samples x 2 cameras" in text.stdout
    assert re.search(r"noise:5\s+\d+\.\d{4}\s+\d+\.\d{4}\s+\d+\.\d%", text.stdout), text.stdout


def test_eval_and_train_bad_input(perturbed_zoo: Path, synth_root: Path, tmp_path: Path) -> None:
    args = ["eval", "LED/1", "--data", str(synth_root), "--registry", str(perturbed_zoo)]
    one_error_line(vszoo(*args, "--perturb", "glare"), "unknown perturbation 'glare'")
    one_error_line(vszoo(*args, "--perturb", "noise:500"), "strength must lie in (0, 64]")
    empty = tmp_path / "photos"
    empty.mkdir()
    (empty / "a.png").write_bytes(b"not an image")
    one_error_line(vszoo(*args, "--perturb", "patch", "--photos", str(empty)), "no readable image")
    other = write_dataset(tmp_path / "WIDE", insertions=3, samples=5, component="WIDE")
    one_error_line(
        vszoo("eval", "LED/1", "--data", str(other), "--registry", str(perturbed_zoo)),
        "regresses 'LED'; the dataset is of 'WIDE'",
    )
    nosplit = write_dataset(tmp_path / "LED", insertions=3, samples=5, splits=False)
    one_error_line(
        vszoo("eval", "LED/1", "--data", str(nosplit), "--registry", str(perturbed_zoo)),
        "stores no test or val split",
    )
    zoo = tmp_path / "zoo"
    train_args = ["train", "--data", str(synth_root), "--registry", str(zoo), "--epochs", "1"]
    one_error_line(vszoo(*train_args, "--perturb", "glare"), "unknown perturbation 'glare'")
    one_error_line(vszoo(*train_args, "--perturb", "patch:0.9"), "strength must lie in (0, 0.5]")
    one_error_line(
        vszoo(*train_args, "--perturb", "patch", "--photos", str(empty)), "no readable image"
    )
    one_error_line(
        vszoo(*train_args, "--perturb", "glow", "--perturb-share", "2"), "share must lie in (0, 1]"
    )
    one_error_line(vszoo(*train_args, "--photos", "eval"), "--photos need --perturb SPEC")
    assert not zoo.exists()  # nothing written
