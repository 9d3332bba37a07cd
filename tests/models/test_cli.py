"""The vszoo CLI through subprocesses: exit codes, one-line errors, JSON on stdout only."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.models.conftest import REPO


def vszoo(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    full_env = {**os.environ, "PYTHONPATH": str(REPO), **(env or {})}
    return subprocess.run(
        [sys.executable, "-m", "models.cli", *args],
        capture_output=True,
        text=True,
        env=full_env,
        timeout=600,
    )


def one_error_line(proc: subprocess.CompletedProcess[str], text: str) -> None:
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("vszoo") and "error:" in lines[0] and text in lines[0], lines[0]
    assert "Traceback" not in proc.stderr


def test_help_and_no_command() -> None:
    proc = vszoo("--help")
    assert proc.returncode == 0
    for command in ("train", "list", "show", "promote", "copy", "verify", "export", "archs"):
        assert command in proc.stdout
    assert vszoo().returncode == 2
    assert "--registry" in vszoo("train", "--help").stdout


@pytest.fixture(scope="module")
def zoo(tmp_path_factory: pytest.TempPathFactory, synth_root: Path) -> Path:
    """A registry with one version trained through the CLI."""
    root = tmp_path_factory.mktemp("cli") / "zoo"
    proc = vszoo(
        "train",
        "--data",
        str(synth_root),
        "--registry",
        str(root),
        "--epochs",
        "1",
        "--no-leaky-contrast",
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["published"]["ref"] == "LED/1" and summary["deployed"] is None
    published, m = summary["published"], summary["metrics"]
    assert published["aliases"] == ["candidate"] and published["version"] == 1
    assert published["test_rmse_mm"] == m["test_rmse_mm"] and m["gate_split"] == "test"
    assert "train LED" in proc.stderr  # progress on stderr
    return root


def test_train_deploy_flag_applies_the_gate(zoo: Path, synth_root: Path) -> None:
    proc = vszoo(
        "train",
        "--data",
        str(synth_root),
        "--registry",
        str(zoo),
        "--epochs",
        "1",
        "--no-leaky-contrast",
        "--deploy",
        "--quiet",
    )
    assert proc.returncode == 1  # trained and published, but fails the gate: not deployed
    assert "LED/2: in-plane RMSE val " in proc.stdout and " mm, test " in proc.stdout
    assert "fails the gate" in proc.stdout and "on test" in proc.stdout
    assert "fails the deploy gate; not deployed" in proc.stderr
    assert (
        "deployed"
        not in json.loads(vszoo("list", "--registry", str(zoo), "--json").stdout)[1]["aliases"]
    )


def test_list_show_promote_verify(zoo: Path) -> None:
    reg = ("--registry", str(zoo))
    rows = json.loads(vszoo("list", "--json", *reg).stdout)
    assert rows[0]["ref"] == "LED/1" and rows[0]["arch"] == "compact"
    assert set(rows[0]) == {
        "component",
        "version",
        "ref",
        "arch",
        "val_rmse_mm",
        "test_rmse_mm",
        "gate_threshold_mm",
        "passes_gate",
        "aliases",
        "created",
        "task",
        "test_rotation_rmse_deg",
    }
    assert rows[0]["task"] == "in-plane" and rows[0]["test_rotation_rmse_deg"] is None
    text = vszoo("list", *reg).stdout.splitlines()
    assert text[0].split()[:8] == ["REF", "ARCH", "VAL", "mm", "TEST", "mm", "GATE", "mm"]
    line = text[1].split()
    assert line[0] == "LED/1" and line[2] == f"{rows[0]['val_rmse_mm']:.4f}"
    assert line[3] == f"{rows[0]['test_rmse_mm']:.4f}"
    shown = vszoo("show", "LED/1", *reg)
    assert shown.returncode == 0 and "compact" in shown.stdout
    assert f"val {rows[0]['val_rmse_mm']:.4f} mm, test {rows[0]['test_rmse_mm']:.4f} mm" in (
        shown.stdout
    )
    assert "form           onnx" in shown.stdout
    meta = json.loads(vszoo("show", "LED@latest", "--json", *reg).stdout)
    assert meta["component"] == "LED"
    # environment variable instead of --registry
    env_list = vszoo("list", "--json", env={"PEGVS_REGISTRY": str(zoo)})
    assert json.loads(env_list.stdout)[0]["ref"] == "LED/1"

    refused = vszoo("promote", "LED/1", "deployed", *reg)
    one_error_line(refused, "fails the deploy gate")
    one_error_line(vszoo("show", "LED", *reg), "LED has no 'deployed' version")
    forced = vszoo(
        "promote", "LED/1", "deployed", "--force", "--reason", "bring-up", "--json", *reg
    )
    assert forced.returncode == 0
    record = json.loads(forced.stdout)
    assert record["forced"] is True and record["reason"] == "bring-up"
    assert record["ref"] == "LED/1" and record["alias"] == "deployed"
    assert record["gate"]["passed"] is False
    assert record["gate"]["test_rmse_mm"] == rows[0]["test_rmse_mm"]
    assert "FORCED" in vszoo("show", "LED", *reg).stdout
    assert vszoo("promote", "LED/1", "qa", *reg).stdout.strip() == "LED@qa -> LED/1"

    ok = vszoo("verify", *reg)
    assert ok.returncode == 0 and ok.stdout.strip() == "ok"
    weights = zoo / "LED" / "1" / "weights.pt"
    weights.chmod(0o644)
    data = weights.read_bytes()
    weights.write_bytes(data[:-10])
    try:
        bad = vszoo("verify", "--json", *reg)
        assert bad.returncode == 1
        report = json.loads(bad.stdout)
        assert report["ok"] is False and "LED/1: weights.pt is truncated" in report["problems"][0]
        one_error_line(
            vszoo("export", "LED/1", "--format", "onnx", "--out", "x.onnx", *reg),
            "weights.pt is truncated",
        )
    finally:
        weights.write_bytes(data)


def test_copy_between_registries(zoo: Path, tmp_path: Path) -> None:
    cell = tmp_path / "cell"
    proc = vszoo("copy", "LED/1", "--from", str(zoo), "--alias", "plain", "--registry", str(cell))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"LED/1 (alias plain) <- LED/1 of {zoo}"
    proc = vszoo("copy", "LED/1", "--from", str(zoo), "--registry", str(cell), "--json")
    assert proc.returncode == 0 and json.loads(proc.stdout)["ref"] == "LED/2"
    one_error_line(
        vszoo("copy", "LED/1", "--from", str(cell), "--registry", str(cell)), "its own registry"
    )
    one_error_line(
        vszoo("copy", "LED/1", "--from", str(tmp_path / "none"), "--registry", str(cell)),
        "no registry at",
    )
    one_error_line(vszoo("copy", "LED/1", "--registry", str(cell)), "--from")


def test_export_writes_files(zoo: Path, tmp_path: Path) -> None:
    out = tmp_path / "led.pt"
    proc = vszoo(
        "export", "LED/1", "--format", "torchscript", "--out", str(out), "--registry", str(zoo)
    )
    assert proc.returncode == 0 and Path(proc.stdout.strip()) == out and out.stat().st_size > 1000
    onnx = tmp_path / "led.onnx"
    proc = vszoo("export", "LED/1", "--format", "onnx", "--out", str(onnx), "--registry", str(zoo))
    assert proc.returncode == 0
    import onnx as onnx_lib

    onnx_lib.checker.check_model(onnx_lib.load(str(onnx)))


def test_bad_references_and_arguments(zoo: Path, tmp_path: Path) -> None:
    reg = ("--registry", str(zoo))
    one_error_line(vszoo("show", "LED/x", *reg), "bad model reference 'LED/x'")
    one_error_line(vszoo("show", "LED/9", *reg), "LED has no version 9")
    one_error_line(vszoo("show", "PH/1", *reg), "no component 'PH'")
    one_error_line(vszoo("promote", "LED/1", "Bad Alias", *reg), "bad alias")
    one_error_line(vszoo("list", "--registry", str(tmp_path / "none")), "no registry at")
    one_error_line(
        vszoo("export", "LED/1", "--format", "tflite", "--out", "x", *reg), "invalid choice"
    )
    one_error_line(
        vszoo("train", "--data", str(tmp_path), "--epochs", "0", *reg), "positive integer"
    )
    one_error_line(
        vszoo("train", "--data", str(tmp_path / "none"), *reg), "cannot open the dataset"
    )
    one_error_line(vszoo("train", *reg), "--data")
    one_error_line(
        vszoo("train", "--data", str(tmp_path), "--arch-option", "keypoints", *reg),
        "expected NAME=VALUE",
    )
    one_error_line(
        vszoo("train", "--data", str(tmp_path), "--warmup-epochs", "-1", *reg),
        "expected a number >= 0",
    )
    one_error_line(  # 0 turns a card's warmup off: it parses, and the dataset is what fails
        vszoo("train", "--data", str(tmp_path / "none"), "--warmup-epochs", "0", *reg),
        "cannot open the dataset",
    )
    one_error_line(vszoo("frobnicate"), "invalid choice")


def test_archs_lists_parameters() -> None:
    rows = json.loads(vszoo("archs", "--json").stdout)
    by_name = {r["name"]: r for r in rows}
    assert by_name["resnet50"]["pretrained_format"] == "torchvision"
    assert by_name["compact"]["parameters"] < by_name["resnet18"]["parameters"]
