"""Benchmark: inference latency of one servo iteration (the crops of both cameras in one batch).

For the compact default and for the paper's ResNet50, eager PyTorch against
the exported forms (frozen TorchScript, ONNX Runtime), on this CPU with
``--threads`` (2).  The paper's figure is about 130 ms per iteration on a laptop
CPU (ResNet50); the figure to reach for the default is <= 10 ms.  Then the
deployed path — :class:`models.Regressor` over the TorchScript form, uint8 crops
in, ``y`` out, in a fresh process as the cell loads it — with one intra-op thread
(the regressor's default) against two, on a quiet machine and beside a running
``vszoo train`` (the trainer that ``vsplant configure`` runs beside the servo).
Prints a table and writes ``bench/inference.json``.

    python bench/inference.py [--iterations 200] [--resolution 64] [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch

from models import DeployModule, Regressor, build_model, count_parameters
from models.export import load_torchscript, onnx_bytes, torchscript_bytes
from models.preprocess import Preprocessing

TARGET_MS = 10.0
TRAINER_WARMUP_S = 15.0
PAPER_MS = 130.0


def _trained_like(arch: str) -> DeployModule:
    """A model with non-trivial BatchNorm statistics (timing does not depend on the weights)."""
    net, _ = build_model(arch, y_scale=0.05)
    with torch.no_grad():
        for name, buf in net.named_buffers():
            if name.endswith("running_var"):
                buf.uniform_(0.5, 1.5)
    return DeployModule(net).eval()


def _time(fn: Callable[[], Any], iterations: int, budget_s: float) -> dict[str, float]:
    for _ in range(5):
        fn()
    samples = []
    start = time.perf_counter()
    for _ in range(iterations):
        t0 = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - t0) * 1e3)
        if time.perf_counter() - start > budget_s:
            break
    samples.sort()
    return {
        "median_ms": statistics.median(samples),
        "p90_ms": samples[int(0.9 * (len(samples) - 1))],
        "min_ms": samples[0],
        "runs": float(len(samples)),
    }


def _start_trainer(folder: Path) -> subprocess.Popen[bytes]:
    """The competing process: ``vszoo train`` on a small sim dataset, as the trainer that
    ``vsplant configure`` runs beside the servo; returns once it is past its start-up."""
    data = folder / "LED"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    build = [sys.executable, "-m", "vsdata.cli", "build", "--source", "sim", "--card", "LED"]
    build += ["--insertions", "8", "--samples", "100", "--out", str(data), "--quiet"]
    subprocess.run(build, check=True, env=env, capture_output=True)
    train = [sys.executable, "-m", "models.cli", "train", "--data", str(data), "--quiet"]
    train += ["--registry", str(folder / "zoo"), "--epochs", "100000", "--no-leaky-contrast"]
    trainer = subprocess.Popen(train, env=env, stdout=subprocess.DEVNULL)
    time.sleep(TRAINER_WARMUP_S)
    if trainer.poll() is not None:
        raise RuntimeError(f"the competing trainer exited with {trainer.returncode}")
    return trainer


_CHILD = "import sys; sys.path.insert(0, sys.argv[1]); import inference; inference._child()"


def _child() -> None:
    """In the fresh process: time the regressor over the TorchScript file ``argv[2]`` with
    ``argv[3]`` threads and print :func:`_time`'s figures as JSON."""
    path, threads, cams, r, iterations, budget = sys.argv[2:8]
    regressor = Regressor(
        load_torchscript(Path(path).read_bytes()),
        Preprocessing(int(r), int(cams), 10e-3),
        {},
        threads=int(threads),
    )
    crops = np.random.default_rng(0).integers(0, 256, (int(cams), int(r), int(r), 3), np.uint8)
    print(json.dumps(_time(partial(regressor, crops), int(iterations), float(budget))))


def _deployed_path(args: argparse.Namespace, budget_s: float) -> list[dict[str, Any]]:
    """The regressor over TorchScript in a fresh process (as the cell loads it), 1 vs 2
    threads, quiet and beside a trainer."""
    rows = []
    for contended in (False, True):
        scratch = tempfile.TemporaryDirectory(prefix="pegvs-bench-")
        model = Path(scratch.name) / "model.torchscript.pt"
        model.write_bytes(torchscript_bytes(_trained_like("compact")))
        trainer = _start_trainer(Path(scratch.name)) if contended else None
        try:
            for threads in (1, 2):
                child = [sys.executable, "-c", _CHILD, str(Path(__file__).parent), str(model)]
                child += [str(threads), str(args.cameras), str(args.resolution)]
                child += [str(args.iterations), str(budget_s)]
                out = subprocess.run(child, check=True, capture_output=True, text=True)
                timing = json.loads(out.stdout)
                rows.append({"threads": threads, "contended": contended, **timing})
                print(
                    f"Regressor (compact, TorchScript) threads {threads}"
                    f" {'beside a trainer' if contended else 'quiet':<16}"
                    f" median {timing['median_ms']:7.2f} ms  p90 {timing['p90_ms']:7.2f} ms"
                )
        finally:
            if trainer is not None:
                trainer.kill()
                trainer.wait()
            scratch.cleanup()
    return rows


def main() -> None:
    """Run the benchmark."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=200)
    parser.add_argument("--resolution", type=int, default=64)
    parser.add_argument("--cameras", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--budget", type=float, default=20.0, help="seconds per measurement at most"
    )
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("inference.json"))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    crops = torch.randint(
        0, 256, (1, args.cameras, args.resolution, args.resolution, 3), dtype=torch.uint8
    )
    results: list[dict[str, Any]] = []
    try:
        import onnxruntime as ort
    except ImportError:
        ort = None
    for arch in ("compact", "resnet50"):
        module = _trained_like(arch)
        params = count_parameters(module)
        scripted = load_torchscript(torchscript_bytes(module))
        forms: dict[str, Callable[[], Any]] = {}

        def eager(m: DeployModule = module) -> Any:
            with torch.inference_mode():
                return m(crops)

        def script(m: torch.jit.ScriptModule = scripted) -> Any:
            with torch.inference_mode():
                return m(crops)

        forms["eager"] = eager
        forms["torchscript"] = script
        if ort is not None:
            options = ort.SessionOptions()
            options.intra_op_num_threads = args.threads
            options.inter_op_num_threads = 1
            session = ort.InferenceSession(
                onnx_bytes(module, args.cameras, args.resolution),
                options,
                providers=["CPUExecutionProvider"],
            )
            feed = {"crops": crops.numpy()}

            def onnx_run(s: Any = session, f: dict[str, Any] = feed) -> Any:
                return s.run(None, f)

            forms["onnxruntime"] = onnx_run
        reference = eager().numpy()
        for form, fn in forms.items():
            out = fn()
            got = out[0] if isinstance(out, list) else out.numpy()
            timing = _time(fn, args.iterations, args.budget)
            results.append(
                {
                    "arch": arch,
                    "form": form,
                    "parameters": params,
                    "max_abs_diff_vs_eager": float(np.max(np.abs(got - reference))),
                    **timing,
                }
            )
            print(
                f"{arch:<9} {form:<12} median {timing['median_ms']:7.2f} ms  "
                f"p90 {timing['p90_ms']:7.2f} ms  ({params / 1e6:.2f} M params)"
            )
    deployed = _deployed_path(args, args.budget)
    best_default = min(r["median_ms"] for r in results if r["arch"] == "compact")
    baseline = next(r for r in results if r["arch"] == "resnet50" and r["form"] == "eager")
    summary = {
        "benchmark": "inference latency of one servo iteration (all cameras in one batch)",
        "input": [1, args.cameras, args.resolution, args.resolution, 3],
        "threads": args.threads,
        "cpu": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
        "torch": torch.__version__,
        "results": results,
        "deployed_regressor": deployed,
        "default_best_median_ms": best_default,
        "target_ms": TARGET_MS,
        "meets_target": best_default <= TARGET_MS,
        "baseline_resnet50_eager_median_ms": baseline["median_ms"],
        "speedup_vs_resnet50_eager": baseline["median_ms"] / best_default,
        "paper_ms_laptop_cpu_resnet50": PAPER_MS,
    }
    args.out.write_text(json.dumps(summary, indent=1) + "\n")
    print(
        f"default (compact) best: {best_default:.2f} ms per iteration (target <= {TARGET_MS} ms: "
        f"{'met' if summary['meets_target'] else 'NOT met'}); ResNet50 eager "
        f"{baseline['median_ms']:.1f} ms (paper: ~{PAPER_MS:.0f} ms on a laptop CPU); "
        f"load average {summary['load_average_1min']:.1f}; wrote {args.out}"
    )


if __name__ == "__main__":
    main()
