"""The registry: versions, aliases, references, immutability, integrity, the gate, concurrency."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from models import (
    GateError,
    InputError,
    IntegrityError,
    ModelRef,
    ModelRefError,
    OnnxModel,
    Registry,
    RegistryError,
    TrainResult,
    default_root,
    load_regressor,
    train,
)
from tests.models._old_registry import publish_format1
from tests.models.conftest import REPO, write_card
from vsdata import Dataset, DatasetWriter, load_card


@pytest.fixture
def registry(tmp_path: Path, trained: TrainResult) -> Registry:
    reg = Registry(tmp_path / "zoo")
    reg.publish(trained)
    reg.publish(trained)
    return reg


def _sha_of_tree(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_refs_parse_and_print() -> None:
    assert ModelRef.parse("LED") == ModelRef("LED")
    assert str(ModelRef.parse("LED")) == "LED@deployed"
    assert ModelRef.parse("LED@candidate") == ModelRef("LED", alias="candidate")
    assert ModelRef.parse("C1/12") == ModelRef("C1", version=12)
    for bad in ("", "LED/", "LED/x", "LED@", "LED@Bad", "LED/1/2", "@deployed", "a b"):
        with pytest.raises(ModelRefError, match=r"bad model reference.*COMPONENT@ALIAS"):
            ModelRef.parse(bad)
    with pytest.raises(ModelRefError, match="versions start at 1"):
        ModelRef.parse("LED/0")


def test_default_root_follows_the_environment(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("PEGVS_REGISTRY", str(tmp_path / "env-zoo"))
    assert default_root() == tmp_path / "env-zoo"
    assert Registry().root == tmp_path / "env-zoo"
    monkeypatch.delenv("PEGVS_REGISTRY")
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    assert default_root() == tmp_path / "xdg" / "pegvs" / "registry"


def test_versions_aliases_and_resolution(registry: Registry, trained: TrainResult) -> None:
    rows = registry.list_versions()
    assert [r.ref for r in rows] == ["LED/1", "LED/2"]
    assert rows[1].aliases == ("candidate",) and rows[0].aliases == ()  # candidate moved
    assert rows[0].test_rmse_mm == pytest.approx(trained.metrics["test_rmse_mm"])
    assert rows[0].val_rmse_mm == pytest.approx(trained.metrics["val_rmse_mm"])
    with pytest.raises(dataclasses.FrozenInstanceError):
        rows[0].version = 3  # type: ignore[misc]
    assert registry.resolve("LED/1") == ("LED", 1)
    assert registry.resolve("LED@candidate") == ("LED", 2)
    assert registry.resolve("LED@latest") == ("LED", 2)
    with pytest.raises(ModelRefError, match=r"LED has no 'deployed' version.*versions: 1, 2"):
        registry.resolve("LED")
    registry.promote("LED/1", "staging")
    assert registry.resolve("LED@staging") == ("LED", 1)
    registry.promote("LED@candidate", "staging")  # an alias moves
    assert registry.resolve("LED@staging") == ("LED", 2)
    assert registry.aliases("LED")["staging"]["previous"] == 1
    with pytest.raises(ModelRefError, match=r"LED has no version 7 \(versions: 1, 2\)"):
        registry.resolve("LED/7")
    with pytest.raises(ModelRefError, match=r"no component 'PH' in registry .*components: LED"):
        registry.resolve("PH")
    with pytest.raises(ModelRefError, match="no 'prod' version"):
        registry.load("LED@prod")
    with pytest.raises(RegistryError, match="'latest' always names the newest"):
        registry.promote("LED/1", "latest")
    with pytest.raises(RegistryError, match="bad alias 'Prod!'"):
        registry.promote("LED/1", "Prod!")
    with pytest.raises(GateError, match="publish cannot set 'deployed'"):
        registry.publish(trained, alias="deployed")
    events = registry.events()
    assert [e["event"] for e in events] == ["publish", "publish", "promote", "promote"]


def test_versions_are_immutable(registry: Registry, trained: TrainResult) -> None:
    v1 = registry.root / "LED" / "1"
    before = _sha_of_tree(v1)
    for path in v1.iterdir():
        assert not path.stat().st_mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH), path
    registry.publish(trained)
    registry.promote("LED/1", "old")
    assert _sha_of_tree(v1) == before
    # a leftover version directory (an interrupted publish) is never reused
    (registry.root / "LED" / "4").mkdir()
    row = registry.publish(trained)
    assert row.version == 5 and row.ref == "LED/5"
    assert any("LED/4: on disk but not in the index" in p for p in registry.verify())


def test_version_files_and_model_card(
    registry: Registry, trained: TrainResult, synth_root: Path
) -> None:
    from models._modelcard import parse_header

    folder = registry.root / "LED" / "2"
    names = {p.name for p in folder.iterdir()}
    assert names == {
        "weights.pt",
        "model.onnx",
        "metadata.json",
        "metrics.json",
        "training.json",
        "dataset.json",
        "MODEL_CARD.md",
        "manifest.json",
    }
    card = (folder / "MODEL_CARD.md").read_text()
    header = parse_header(card)
    assert header["component"] == "LED" and header["version"] == 2
    assert header["architecture"] == "compact"
    assert header["dataset_fingerprint"] == Dataset.open(synth_root).fingerprint()
    assert header["val_rmse_mm"] == pytest.approx(trained.metrics["val_rmse_mm"])
    assert header["test_rmse_mm"] == pytest.approx(trained.metrics["test_rmse_mm"])
    assert header["gate_split"] == "test" and header["deploy_form"] == "onnx"
    for section in ("## Intended use", "## Data", "## Metrics", "## Limits", "predict-zero"):
        assert section in card
    # val and test side by side: one row, the val figure then the test figure
    m = trained.metrics
    assert "| | val (chose the epoch) | test (decides the gate) |" in card
    assert (
        f"| in-plane error RMSE | {m['val_rmse_mm']:.4f} mm | {m['test_rmse_mm']:.4f} mm |" in card
    )
    assert "| insertions | 1 | 1 |" in card  # the drawn dataset: 4 train, 1 val, 1 test
    training = json.loads((folder / "training.json").read_text())
    assert training["config"]["arch"] == "compact" and len(training["history"]) == 2
    meta = registry.metadata("LED/2")
    assert meta["format_version"] == 2 and meta["deploy_form"] == "onnx"
    assert meta["preprocessing"]["resolution"] == 32
    assert np.allclose(meta["geometry"]["U"], trained.info.U)


def test_load_gives_a_deployable_regressor(registry: Registry, synth_root: Path) -> None:
    crops = np.asarray(Dataset.open(synth_root).insertion("ins000").crops[:5])
    scripted = registry.load("LED/2")  # the deployed form: ONNX under ONNX Runtime
    eager = registry.load("LED/2", form="eager")
    assert scripted.form == "onnx" and registry.load("LED/2", form="onnx").form == "onnx"
    assert scripted.ref == "LED/2" and scripted.version == 2 and scripted.component == "LED"
    y = scripted(crops)
    assert y.shape == (5, 2) and y.dtype == np.float32
    np.testing.assert_allclose(y, eager(crops), atol=1e-5)
    np.testing.assert_allclose(scripted(crops[3]), y[3], atol=1e-6)
    e = scripted.in_plane_error(crops)
    assert e.shape == (5, 3) and np.allclose(e[:, 2], 0.0, atol=1e-12)  # in the plane (l = -z)
    assert scripted.metrics["val_rmse_mm"] > 0
    with pytest.raises(InputError, match="uint8"):
        scripted(crops.astype(np.float32))
    with pytest.raises(InputError, match=r"\[B, 2, 32, 32, 3\], got \[5, 2, 16, 16, 3\]"):
        scripted(crops[:, :, :16, :16])
    with pytest.raises(RegistryError, match="unknown form 'tflite'"):
        registry.load("LED/2", form="tflite")
    with pytest.raises(RegistryError, match=r"LED/2 stores no torchscript form .*vszoo export"):
        registry.load("LED/2", form="torchscript")


def test_the_onnx_form_runs_one_thread(registry: Registry, synth_root: Path) -> None:
    """ONNX Runtime's session: 1 intra-op and 1 inter-op thread by default, like torch's path."""
    crops = np.asarray(Dataset.open(synth_root).insertion("ins001").crops[:3])
    deployed = registry.load("LED/2")
    assert deployed.threads == 1
    options = deployed.module.session(1).get_session_options()
    assert options.intra_op_num_threads == 1 and options.inter_op_num_threads == 1
    y = deployed(crops)
    deployed.threads = None  # ONNX Runtime's own setting: another session, the same y
    np.testing.assert_allclose(deployed(crops), y, atol=1e-6)
    assert deployed.module.session(None).get_session_options().intra_op_num_threads == 0


def test_a_forward_pass_runs_on_the_regressors_threads(
    registry: Registry, synth_root: Path
) -> None:
    import torch

    crops = np.asarray(Dataset.open(synth_root).insertion("ins000").crops[:2])
    eager = registry.load("LED/2", form="eager")
    seen: list[int] = []
    eager.module.register_forward_pre_hook(lambda *_: seen.append(torch.get_num_threads()))
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        assert eager.threads == 1  # the default: one servo batch of a few small crops
        eager(crops)
        assert torch.get_num_threads() == 2  # torch's setting is restored
        eager.threads = None  # leave torch's setting alone
        eager(crops)
        assert seen == [1, 2]
    finally:
        torch.set_num_threads(before)


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        ("flip", "weights.pt fails its sha256 check"),
        ("truncate", "model.onnx is truncated"),
        ("delete", "metrics.json is missing"),
        ("manifest", "manifest.json does not match the index"),
    ],
)
def test_tampered_or_truncated_artifacts_are_refused(
    registry: Registry, damage: str, message: str
) -> None:
    folder = registry.root / "LED" / "1"
    target = {
        "flip": "weights.pt",
        "truncate": "model.onnx",
        "delete": "metrics.json",
        "manifest": "manifest.json",
    }[damage]
    path = folder / target
    path.chmod(0o644)
    data = path.read_bytes()
    if damage == "flip":
        path.write_bytes(data[:1000] + bytes([data[1000] ^ 1]) + data[1001:])
    elif damage == "truncate":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "delete":
        path.unlink()
    else:
        path.write_bytes(data.replace(b'"version": 1', b'"version": 1 '))
    with pytest.raises(IntegrityError, match=message):
        registry.load("LED/1")
    with pytest.raises(IntegrityError, match=message):
        registry.metadata("LED/1")
    assert any(message in p for p in registry.verify())
    registry.load("LED/2")  # the other version is untouched and loads


def test_a_version_copied_from_another_registry(
    registry: Registry, tmp_path: Path, synth_root: Path
) -> None:
    cell = Registry(tmp_path / "cell")
    row = cell.copy_from(registry, "LED/2", alias="perturbed")
    assert (row.ref, row.aliases) == ("LED/1", ("perturbed",))
    source_row = next(r for r in registry.list_versions() if r.ref == "LED/2")
    assert (row.val_rmse_mm, row.test_rmse_mm, row.passes_gate) == (
        source_row.val_rmse_mm,
        source_row.test_rmse_mm,
        source_row.passes_gate,
    )
    for name in ("weights.pt", "model.onnx", "metrics.json", "training.json", "dataset.json"):
        assert (cell.root / "LED/1" / name).read_bytes() == (
            registry.root / "LED/2" / name
        ).read_bytes()
    meta = cell.metadata("LED@perturbed")
    origin = meta["copied_from"]
    source_index = json.loads((registry.root / "index.json").read_text())
    assert origin["ref"] == "LED/2" and origin["registry"] == str(registry.root.resolve())
    assert (
        origin["manifest_sha256"]
        == (source_index["components"]["LED"]["versions"]["2"]["manifest_sha256"])
    )
    assert meta["version"] == 1 and meta["metrics"] == registry.metadata("LED/2")["metrics"]
    assert "Copied from LED/2" in (cell.root / "LED/1/MODEL_CARD.md").read_text()
    assert cell.verify() == []
    assert cell.events()[-1]["event"] == "copy" and cell.events()[-1]["ref"] == "LED/1"
    crops = np.asarray(Dataset.open(synth_root).insertion("ins000").crops[:4])
    np.testing.assert_array_equal(cell.load("LED@perturbed")(crops), registry.load("LED/2")(crops))
    assert cell.copy_from(registry, "LED/1").ref == "LED/2"  # the next version, no alias
    assert cell.aliases("LED").keys() == {"perturbed"}


def test_a_copy_is_refused_whole(registry: Registry, tmp_path: Path) -> None:
    cell = Registry(tmp_path / "cell")
    with pytest.raises(GateError, match="use promote"):
        cell.copy_from(registry, "LED/1", alias="deployed")
    with pytest.raises(RegistryError, match="its own registry"):
        registry.copy_from(Registry(registry.root), "LED/1")
    with pytest.raises(ModelRefError, match="no version 7"):
        cell.copy_from(registry, "LED/7")
    with pytest.raises(RegistryError, match="no registry at"):
        cell.copy_from(Registry(tmp_path / "none"), "LED/1")
    weights = registry.root / "LED" / "1" / "weights.pt"
    weights.chmod(0o644)
    weights.write_bytes(weights.read_bytes()[:-1] + b"x")
    with pytest.raises(IntegrityError, match=r"weights\.pt fails its sha256 check"):
        cell.copy_from(registry, "LED/1", alias="plain")
    assert not cell.root.exists()  # every check came before the first write


def test_unlisted_file_is_reported(registry: Registry) -> None:
    assert registry.verify() == []
    (registry.root / "LED" / "2" / "extra.bin").write_bytes(b"x")
    assert registry.verify() == ["LED/2: unlisted file 'extra.bin'"]


def test_the_deploy_gate(registry: Registry, tmp_path: Path, trained: TrainResult) -> None:
    threshold = load_card("LED").gate_threshold * 1e3
    gate = registry.gate("LED/1")
    assert gate.threshold_mm == pytest.approx(threshold) and gate.passed is False
    assert gate.test_rmse_mm == pytest.approx(trained.metrics["test_rmse_mm"])
    assert str(REPO / "cards" / "LED.toml") in gate.threshold_source
    with pytest.raises(
        GateError, match=rf"LED/1 fails the deploy gate: test in-plane .* not below {threshold:.4f}"
    ):
        registry.promote("LED/1", "deployed")
    with pytest.raises(ModelRefError):
        registry.resolve("LED")  # the refusal changed nothing
    record = registry.promote("LED/1", "deployed", force=True, reason="bring-up")
    assert record.forced is True and record.reason == "bring-up"
    assert record.gate is not None and record.gate.passed is False
    assert registry.aliases("LED")["deployed"]["forced"] is True
    assert registry.aliases("LED")["deployed"]["gate"]["passed"] is False
    assert registry.aliases("LED")["deployed"]["gate"]["test_rmse_mm"] == gate.test_rmse_mm
    last = registry.events()[-1]
    assert last["event"] == "promote" and last["forced"] is True and last["alias"] == "deployed"
    assert load_regressor("LED", registry=registry.root).ref == "LED/1"
    # other aliases need no gate
    other = registry.promote("LED/1", "candidate")
    assert other.forced is False and other.gate is None


@pytest.mark.parametrize(
    ("val_mm", "test_mm", "passes"),
    [
        (0.010, 0.500, False),  # val below the gate, test above: refused
        (0.500, 0.050, True),  # val above, test below: deploys
        (0.010, 0.0751, False),  # test just above the threshold (0.25 x 0.3 mm)
        (0.010, 0.0749, True),
    ],
)
def test_the_gate_decides_on_the_test_figure(
    tmp_path: Path, trained: TrainResult, val_mm: float, test_mm: float, passes: bool
) -> None:
    """Constructed figures against the LED card's gate, 0.25 x (0.8 - 0.5 mm) = 0.075 mm."""
    metrics = {**trained.metrics, "val_rmse_mm": val_mm, "test_rmse_mm": test_mm}
    result = dataclasses.replace(trained, metrics=metrics)
    assert result.passes_gate is passes
    registry = Registry(tmp_path / "zoo")
    row = registry.publish(result)
    assert (row.val_rmse_mm, row.test_rmse_mm) == (val_mm, test_mm)
    decision = registry.gate(row.ref)
    assert decision.threshold_mm == pytest.approx(0.075)
    assert decision.passed is passes and decision.test_rmse_mm == test_mm
    if passes:
        assert registry.promote(row.ref, "deployed").forced is False
        assert registry.resolve("LED") == ("LED", 1)
    else:
        with pytest.raises(GateError, match=rf"test in-plane error {test_mm:.4f} mm"):
            registry.promote(row.ref, "deployed")


def test_a_version_without_a_test_figure_is_refused(tmp_path: Path, synth_root: Path) -> None:
    """No test split: the gate refuses (never falls back to the val figure that chose the epoch)."""
    root = tmp_path / "LED"
    shutil.copytree(synth_root, root)
    with DatasetWriter.open(root) as writer:  # a split stored without test insertions
        writer.set_splits({"train": ["ins002", "ins003", "ins004", "ins005"], "val": ["ins000"]})
    result = train(root, card="LED", max_epochs=1, leaky_contrast=False, progress=False)
    assert "test_rmse_mm" not in result.metrics and result.metrics["gate_split"] is None
    assert "no test figure" in result.metrics["gate_note"]
    # even a val figure far below the gate does not pass
    result = dataclasses.replace(result, metrics={**result.metrics, "val_rmse_mm": 0.001})
    assert result.passes_gate is False
    registry = Registry(tmp_path / "zoo")
    row = registry.publish(result)
    assert row.test_rmse_mm is None and row.passes_gate is False
    decision = registry.gate(row.ref)
    assert decision.passed is False and decision.test_rmse_mm is None
    assert decision.note is not None and "no test figure" in decision.note
    with pytest.raises(
        GateError, match=r"LED/1 cannot pass the deploy gate: no test figure.*--test"
    ):
        registry.promote(row.ref, "deployed")
    forced = registry.promote(row.ref, "deployed", force=True, reason="no test split")
    assert forced.forced is True


def test_versions_published_the_old_way_keep_loading(
    tmp_path: Path, trained: TrainResult, synth_root: Path
) -> None:
    """A format-1 version (TorchScript, gated on val, no test figure) beside a new one."""
    registry = Registry(tmp_path / "zoo")
    old_ref = publish_format1(registry, trained)
    assert old_ref == "LED/1"
    assert not (registry.root / "LED" / "1" / "model.onnx").exists()
    assert registry.verify() == []
    crops = np.asarray(Dataset.open(synth_root).insertion("ins002").crops[:4])
    old = registry.load("LED@candidate")  # the default form: what the version deploys
    assert old.form == "torchscript" and old.ref == "LED/1"
    eager = registry.load(old_ref, form="eager")
    np.testing.assert_allclose(old(crops), eager(crops), atol=1e-5)
    with pytest.raises(RegistryError, match=r"LED/1 stores no onnx form"):
        registry.load(old_ref, form="onnx")
    (row,) = registry.list_versions()
    assert row.test_rmse_mm is None and row.val_rmse_mm == pytest.approx(
        trained.metrics["val_rmse_mm"]
    )
    assert row.passes_gate is False  # its recorded val decision no longer counts
    assert registry.gate(old_ref).note is not None
    with pytest.raises(GateError, match="no test figure"):
        registry.promote(old_ref, "deployed")
    registry.promote(old_ref, "deployed", force=True, reason="deployed before test splits")
    assert load_regressor("LED", registry=registry.root).form == "torchscript"
    # both forms export from an old version; the ONNX one equals the eager model
    onnx_path = registry.export(old_ref, "onnx", tmp_path / "old.onnx")
    np.testing.assert_allclose(OnnxModel(onnx_path.read_bytes())(crops), eager(crops), atol=1e-5)
    ts_path = registry.export(old_ref, "torchscript", tmp_path / "old.pt")
    assert (
        ts_path.read_bytes() == (registry.root / "LED" / "1" / "model.torchscript.pt").read_bytes()
    )
    # a new publish into the old registry: version 2, ONNX, and both keep loading
    new = registry.publish(trained)
    assert new.ref == "LED/2" and registry.load("LED@candidate").form == "onnx"
    assert registry.load("LED").ref == "LED/1"
    assert registry.verify() == []


def test_a_model_below_the_threshold_deploys_and_the_card_governs(
    tmp_path: Path, wide: tuple[Path, TrainResult]
) -> None:
    card, result = wide
    registry = Registry(tmp_path / "zoo")
    registry.publish(result)
    assert result.passes_gate
    record = registry.promote("WIDE/1", "deployed")
    assert record.forced is False and record.gate is not None and record.gate.passed is True
    assert registry.resolve("WIDE") == ("WIDE", 1)
    # tighten the card's gate: the registry re-reads it, the same model no longer passes
    text = card.read_text()
    try:
        card.write_text(text.replace("gate_fraction = 0.9", "gate_fraction = 0.0001"))
        with pytest.raises(GateError, match="fails the deploy gate"):
            registry.promote("WIDE/1", "deployed")
    finally:
        card.write_text(text)


def test_missing_registry_and_bad_input(tmp_path: Path) -> None:
    empty = Registry(tmp_path / "none")
    with pytest.raises(RegistryError, match=r"no registry at .*none.*PEGVS_REGISTRY"):
        empty.list_versions()
    with pytest.raises(RegistryError, match="no registry"):
        empty.load("LED/1")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "index.json").write_text("{not json")
    with pytest.raises(RegistryError, match="unreadable index"):
        Registry(tmp_path / "bad").list_versions()


PUBLISHER = textwrap.dedent(
    """
    import sys
    import torch
    torch.set_num_threads(1)
    from models import Registry, train
    result = train(sys.argv[1], card="LED", max_epochs=1, leaky_contrast=False, progress=False)
    registry = Registry(sys.argv[2])
    import pathlib, time
    go = pathlib.Path(sys.argv[3])
    while not go.exists():  # start together
        time.sleep(0.01)
    for _ in range(int(sys.argv[4])):
        registry.publish(result)
    registry.promote("LED@latest", "candidate")
    """
)


@pytest.mark.slow
def test_concurrent_publishes_lose_nothing(tmp_path: Path, synth_root: Path) -> None:
    root = tmp_path / "zoo"
    go = tmp_path / "go"
    procs, per = 4, 3
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    children = [
        subprocess.Popen(
            [sys.executable, "-c", PUBLISHER, str(synth_root), str(root), str(go), str(per)],
            env=env,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(procs)
    ]
    import time

    time.sleep(1.0)
    go.touch()
    for child in children:
        _, err = child.communicate(timeout=600)
        assert child.returncode == 0, err
    registry = Registry(root)
    rows = registry.list_versions()
    assert [r.version for r in rows] == list(range(1, procs * per + 1))
    assert registry.verify() == []
    assert len([e for e in registry.events() if e["event"] == "publish"]) == procs * per
    assert len({e["pid"] for e in registry.events()}) == procs
    assert not any((root / ".staging").iterdir())
    for r in rows:
        registry.load(r.ref)


def test_write_card_helper_makes_a_valid_card(tmp_path: Path) -> None:
    card = load_card(write_card(tmp_path, "WIDE", 2.5, 0.9))
    assert card.name == "WIDE" and card.gate_threshold == pytest.approx(0.9 * 2.0e-3)
