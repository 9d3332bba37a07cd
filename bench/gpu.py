"""Benchmark: the paper's ResNet50 (``--arch resnet50``) trained over a card to the deploy gate,
on each device there is, with images per second.

For each device (``cpu``, and ``cuda`` where torch sees a GPU; or ``--devices``) it trains
the card's regressor with ``arch=resnet50`` and ``device=...`` (:mod:`models.training`)
within ``--budget`` seconds, and reports the training images/s (crops through forward and
backward), the inference images/s (eval mode, batches of 256), the val and test in-plane
RMSE against the card's gate, whether and when (``seconds_to_gate``, on the val curve) it
passed, then publishes the model to a temporary registry and loads it back on the CPU
(the deployed ONNX form), checking it predicts what the trained model does: the artefact
of a GPU training loads on any machine.

The data: ``--data DIR``, or a sim build of the card (``--insertions`` x ``--samples``, in
the clean world).  ``--tiny`` is the smoke run this CPU machine can afford (2 + 1 + 1
insertions of 10 samples at 32 px, a 30 s budget); a GPU machine runs it without.

Prints the figures and writes ``bench/gpu.json``.

    python bench/gpu.py [--card LED] [--data DIR] [--devices cpu,cuda] [--budget 600] [--tiny]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(REPO))
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from models import Registry, train  # noqa: E402
from models._metrics import predict_images  # noqa: E402
from vsdata import Dataset  # noqa: E402


def build_data(card: str, out: Path, insertions: int, samples: int, resolution: int | None) -> None:
    cmd = [sys.executable, "-m", "vsdata.cli", "build", "--source", "sim", "--card", card]
    cmd += ["--out", str(out), "--insertions", str(insertions), "--samples", str(samples)]
    cmd += ["--conditions", "none", "--quiet"]
    if resolution:
        cmd += ["--resolution", str(resolution)]
    subprocess.run(cmd, check=True)


def inference_rate(net: torch.nn.Module, crops: np.ndarray, device: torch.device) -> float:
    net = net.to(device).eval()
    flat = crops.reshape(-1, *crops.shape[2:])
    reps = max(1, 2048 // max(1, len(flat)))
    batch = np.concatenate([flat] * reps)[:2048][:, None]  # [S, 1 cam, r, r, 3]
    predict_images(net, batch[:64])  # warm-up
    if device.type == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    predict_images(net, batch)
    if device.type == "cuda":
        torch.cuda.synchronize()
    rate = len(batch) / (time.perf_counter() - t0)
    net.to("cpu")
    return rate


def bench_device(
    device: str, data: Path, card: str, budget: float, epochs: int, registry: Path
) -> dict[str, Any]:
    began = time.perf_counter()
    result = train(
        data,
        card=card,
        arch="resnet50",
        device=device,
        max_seconds=budget,
        max_epochs=epochs,
        patience=epochs,
        leaky_contrast=False,
        progress=False,
    )
    wall = time.perf_counter() - began
    m = result.metrics
    ds = Dataset.open(data)
    val_ids = result.dataset["val"]
    crops = np.concatenate([np.asarray(ds.insertion(i).crops) for i in val_ids])
    where = torch.device("cuda", 0) if m["device"] == "cuda" else torch.device("cpu")
    infer = inference_rate(result.model, crops, where)
    # the published artefact, loaded as a cell loads it, on the CPU
    row = Registry(registry).publish(result, alias=None)
    deployed = Registry(registry).load(row.ref)
    y_deployed = deployed.predict(crops[:8])
    y_trained = predict_images(result.model.cpu(), crops[:8])
    cpu_loadable = bool(np.allclose(np.asarray(y_deployed), y_trained, atol=1e-4))
    out = {
        "device": m["device"],
        "name": torch.cuda.get_device_name(0) if m["device"] == "cuda" else "cpu",
        "threads": m.get("threads"),
        "train_images_per_second": m["train_images_per_second"],
        "inference_images_per_second": infer,
        "epochs": m["epochs"],
        "stop_reason": m["stop_reason"],
        "val_rmse_mm": m["val_rmse_mm"],
        "test_rmse_mm": m.get("test_rmse_mm"),
        "gate_threshold_mm": m["gate_threshold_mm"],
        "passes_gate": m["passes_gate"],
        "seconds_to_gate": m.get("seconds_to_gate"),
        "wall_seconds": wall,
        "published": row.ref,
        "deployed_loads_on_cpu": cpu_loadable,
    }
    print(
        f"{out['name']}: train {out['train_images_per_second']:.0f} images/s, inference"
        f" {infer:.0f} images/s; {out['epochs']} epochs ({out['stop_reason']}), val"
        f" {out['val_rmse_mm']:.4f} mm, test {out['test_rmse_mm'] or float('nan'):.4f} mm,"
        f" gate {out['gate_threshold_mm']:.4f} mm: {'passes' if out['passes_gate'] else 'fails'};"
        f" {row.ref} loads on the CPU: {cpu_loadable}",
        flush=True,
    )
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--card", default="LED")
    p.add_argument("--data", type=Path, default=None)
    p.add_argument("--devices", default=None, help="comma-separated (default: cpu and any cuda)")
    p.add_argument("--budget", type=float, default=600.0, help="seconds of training per device")
    p.add_argument("--epochs", type=int, default=60)
    p.add_argument("--insertions", type=int, default=12)
    p.add_argument("--samples", type=int, default=100)
    p.add_argument("--resolution", type=int, default=None)
    p.add_argument("--tiny", action="store_true", help="the CPU smoke run (see the docstring)")
    args = p.parse_args()
    if args.tiny:
        args.insertions, args.samples, args.resolution = 4, 10, 32
        args.budget, args.epochs = min(args.budget, 30.0), min(args.epochs, 2)
    devices = (
        args.devices.split(",")
        if args.devices
        else ["cpu", *(["cuda"] if torch.cuda.is_available() else [])]
    )
    with tempfile.TemporaryDirectory(prefix="pegvs-bench-gpu-") as tmp:
        data = args.data
        if data is None:
            data = Path(tmp) / args.card
            build_data(args.card, data, args.insertions, args.samples, args.resolution)
        runs = [
            bench_device(d, data, args.card, args.budget, args.epochs, Path(tmp) / "zoo")
            for d in devices
        ]
    result = {
        "card": args.card,
        "arch": "resnet50",
        "tiny": args.tiny,
        "budget_seconds": args.budget,
        "torch": torch.__version__,
        "cuda_available": torch.cuda.is_available(),
        "runs": runs,
    }
    (HERE / "gpu.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {HERE / 'gpu.json'}")


if __name__ == "__main__":
    main()
