"""A version published the old way: format 1, as ``models/registry.py`` wrote it up to 8f6f29b.

Files ``weights.pt``, ``model.torchscript.pt`` (the deployment form then),
``metadata.json`` (``format_version`` 1, ``forms`` torchscript + weights, no
``deploy_form``), ``metrics.json`` (no test figure: the gate was on val then),
``training.json``, ``dataset.json``, ``MODEL_CARD.md`` and the manifest; the
index entry without ``test_rmse_mm``.  The registry of today must keep loading
such versions: this writes one with the old code's steps, so the tests check
that without a registry on disk from back then.
"""

from __future__ import annotations

import io
import os
import tempfile
from pathlib import Path
from typing import Any

import torch

from models.export import torchscript_bytes
from models.registry import (
    DATASET,
    MANIFEST,
    METADATA,
    METRICS,
    MODEL_CARD,
    STAGING,
    TORCHSCRIPT,
    TRAINING,
    WEIGHTS,
    Registry,
    _json_bytes,
    _jsonable,
    _now,
    _sha256,
)
from models.regressor import geometry_record
from models.training import TrainResult

_TEST_KEYS = ("test_", "gate_split", "gate_note")


def publish_format1(registry: Registry, result: TrainResult, alias: str = "candidate") -> str:
    """Publish ``result`` as a format-1 version; its ref."""
    metrics: dict[str, Any] = {
        k: v for k, v in result.metrics.items() if not k.startswith(_TEST_KEYS)
    }
    metrics["passes_gate"] = metrics["val_rmse_mm"] < metrics["gate_threshold_mm"]  # then
    metrics = _jsonable(metrics)
    deploy = result.deploy_module()
    weights = io.BytesIO()
    torch.save(
        {"model_config": result.model_config, "state_dict": result.model.state_dict()}, weights
    )
    training = _jsonable(
        {
            "config": result.config.to_dict(),
            "model_config": result.model_config,
            "history": result.history,
        }
    )
    dataset = _jsonable({**result.dataset, "info": result.info.to_dict()})
    info = result.info
    files = {
        WEIGHTS: weights.getvalue(),
        TORCHSCRIPT: torchscript_bytes(deploy),
        METRICS: _json_bytes(metrics),
        TRAINING: _json_bytes(training),
        DATASET: _json_bytes(dataset),
    }
    component = result.component
    with registry._locked():
        index = registry._read_index()
        entry = index["components"].setdefault(component, {"versions": {}, "aliases": {}})
        version = registry._next_version(component, entry)
        meta = {
            "format": "pegvs-model",
            "format_version": 1,
            "component": component,
            "arch": result.config.arch,
            "model_config": result.model_config,
            "preprocessing": result.preprocessing.to_dict(),
            "geometry": geometry_record(info.U, info.f, info.z, info.l, info.h),
            "cameras": [c.to_dict() for c in info.cameras],
            "metrics": metrics,
            "card": result.card,
            "dataset": {
                k: dataset[k]
                for k in ("fingerprint", "source", "split_source", "train", "val", "test", "root")
            },
            "training": training["config"],
            "forms": {"torchscript": TORCHSCRIPT, "weights": WEIGHTS},
            "torch_version": torch.__version__,
            "version": version,
            "created": _now(),
        }
        files[METADATA] = _json_bytes(_jsonable(meta))
        files[MODEL_CARD] = (
            f"---\ncomponent: {component!r}\n---\n# {component}/{version}\n".encode()
        )
        manifest = _json_bytes(
            {
                "component": component,
                "version": version,
                "files": {
                    n: {"sha256": _sha256(d), "size": len(d)} for n, d in sorted(files.items())
                },
            }
        )
        (registry.root / STAGING).mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(dir=registry.root / STAGING))
        staging.chmod(0o755)
        for name, data in {**files, MANIFEST: manifest}.items():
            (staging / name).write_bytes(data)
            (staging / name).chmod(0o444)
        (registry.root / component).mkdir(exist_ok=True)
        os.rename(staging, registry.root / component / str(version))
        entry["versions"][str(version)] = {
            "manifest_sha256": _sha256(manifest),
            "created": meta["created"],
            "arch": meta["arch"],
            "val_rmse_mm": metrics.get("val_rmse_mm"),
            "gate_threshold_mm": metrics.get("gate_threshold_mm"),
            "passes_gate": metrics.get("passes_gate"),
        }
        entry["aliases"][alias] = {"version": version, "set_at": meta["created"], "forced": False}
        registry._write_index(index)
    return f"{component}/{version}"
