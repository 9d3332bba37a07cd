"""Benchmark: inference latency of one servo iteration (the crops of both cameras in one batch).

First, for the compact default and for the paper's ResNet50, eager PyTorch
against the exported forms (frozen TorchScript, ONNX Runtime), on this CPU with
``--threads`` (2): what each form costs, for reference.  The paper's figure is
about 130 ms per iteration on a laptop CPU (ResNet50).

Then the target, <= 10 ms per servo iteration for the default, is judged on the
path the cell deploys: a compact model trained (one epoch) and published into a
fresh registry, promoted to ``LED@deployed``, and loaded in a fresh process by
``Registry.load(ref)`` with its default form — whatever runtime that is (the
bench reports it: TorchScript or ONNX Runtime) — uint8 crops in, ``y`` out,
with one intra-op thread (the regressor's default) against two, with no
trainer of ours and beside a running ``vszoo train`` (the trainer that ``vsplant
configure`` runs beside the servo); the machine is shared, so "no trainer" is
not a quiet machine: the load average is recorded.  Its baseline, in the same fresh process,
is the same version loaded eager (``form="eager"``, the network rebuilt from
its weights), timed in alternation with it.  Prints a table and writes
``bench/inference.json`` (with the load average).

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
from models.regressor import INFERENCE_THREADS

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


def _build_data(folder: Path) -> Path:
    """A small sim dataset of the LED card (8 insertions x 100 samples)."""
    data = folder / "LED"
    build = [sys.executable, "-m", "vsdata.cli", "build", "--source", "sim", "--card", "LED"]
    build += ["--insertions", "8", "--samples", "100", "--out", str(data), "--quiet"]
    subprocess.run(build, check=True, env=_env(), capture_output=True)
    return data


def _env() -> dict[str, str]:
    return {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def _publish(data: Path, registry: Path) -> str:
    """Train one epoch, publish, promote (forced: one epoch does not pass the gate)."""
    train = [sys.executable, "-m", "models.cli", "train", "--data", str(data), "--quiet"]
    train += ["--registry", str(registry), "--epochs", "1", "--no-leaky-contrast"]
    subprocess.run(train, check=True, env=_env(), capture_output=True)
    promote = [sys.executable, "-m", "models.cli", "promote", "LED/1", "deployed", "--force"]
    subprocess.run(
        [*promote, "--registry", str(registry)], check=True, env=_env(), capture_output=True
    )
    return "LED@deployed"


def _start_trainer(data: Path, registry: Path) -> subprocess.Popen[bytes]:
    """The competing process: ``vszoo train`` on the sim dataset, as the trainer that
    ``vsplant configure`` runs beside the servo; returns once it is past its start-up."""
    train = [sys.executable, "-m", "models.cli", "train", "--data", str(data), "--quiet"]
    train += ["--registry", str(registry), "--epochs", "100000", "--no-leaky-contrast"]
    trainer = subprocess.Popen(train, env=_env(), stdout=subprocess.DEVNULL)
    time.sleep(TRAINER_WARMUP_S)
    if trainer.poll() is not None:
        raise RuntimeError(f"the competing trainer exited with {trainer.returncode}")
    return trainer


_CHILD = "import sys; sys.path.insert(0, sys.argv[1]); import inference; inference._child()"


def runtime_of(regressor: Regressor) -> str:
    """Which runtime a loaded regressor's forward pass goes through."""
    form = getattr(regressor, "form", None)
    module = regressor.module
    kind = f"{type(module).__module__}.{type(module).__qualname__}"
    if form == "onnx" or "onnx" in kind.lower():
        return f"ONNX Runtime ({kind})"
    if form == "torchscript" or isinstance(module, torch.jit.ScriptModule):
        return f"TorchScript ({kind})"
    if form == "eager" or isinstance(module, torch.nn.Module):
        return f"eager PyTorch ({kind})"
    return f"{form or 'unknown'} ({kind})"


def _time_alternating(
    fns: dict[str, Callable[[], Any]], iterations: int, budget_s: float
) -> dict[str, dict[str, float]]:
    """:func:`_time`'s figures of several calls timed in alternation (one call of each per
    round), so that they share the machine's load as it drifts."""
    for fn in fns.values():
        for _ in range(5):
            fn()
    samples: dict[str, list[float]] = {name: [] for name in fns}
    start = time.perf_counter()
    for _ in range(iterations):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            samples[name].append((time.perf_counter() - t0) * 1e3)
        if time.perf_counter() - start > budget_s:
            break
    out = {}
    for name, values in samples.items():
        values.sort()
        out[name] = {
            "median_ms": statistics.median(values),
            "p90_ms": values[int(0.9 * (len(values) - 1))],
            "min_ms": values[0],
            "runs": float(len(values)),
        }
    return out


def _child() -> None:
    """In the fresh process: load ``argv[3]`` from the registry ``argv[2]`` as the cell does
    (``Registry.load`` with its default form) and eager, time both in alternation with
    ``argv[4]`` threads, print the figures as JSON."""
    from models import Registry

    root, ref, threads, iterations, budget = sys.argv[2:7]
    registry = Registry(root)
    loaded = {"deployed": registry.load(ref), "eager": registry.load(ref, form="eager")}
    calls: dict[str, Callable[[], Any]] = {}
    for name, regressor in loaded.items():
        regressor.threads = int(threads)
        p = regressor.preprocessing
        crops = np.random.default_rng(0).integers(
            0, 256, (p.n_cameras, p.resolution, p.resolution, 3), np.uint8
        )
        calls[name] = partial(regressor, crops)
    timing = _time_alternating(calls, int(iterations), float(budget))
    out = {name: {"runtime": runtime_of(loaded[name]), **timing[name]} for name in loaded}
    print(json.dumps(out))


def _deployed_path(args: argparse.Namespace, budget_s: float) -> list[dict[str, Any]]:
    """The deployed regressor in a fresh process (as the cell loads it) against the same
    version eager, 1 vs 2 threads, with no trainer and beside one."""
    rows = []
    with tempfile.TemporaryDirectory(prefix="pegvs-bench-") as scratch:
        folder = Path(scratch)
        data = _build_data(folder)
        ref = _publish(data, folder / "zoo")
        for contended in (False, True):
            trainer = _start_trainer(data, folder / "zoo-trainer") if contended else None
            try:
                for threads in (1, 2):
                    child = [sys.executable, "-c", _CHILD, str(Path(__file__).parent)]
                    child += [str(folder / "zoo"), ref, str(threads)]
                    child += [str(args.iterations), str(budget_s)]
                    out = subprocess.run(child, check=True, capture_output=True, text=True)
                    timing = json.loads(out.stdout)
                    deployed, eager = timing["deployed"], timing["eager"]
                    rows.append(
                        {
                            "ref": ref,
                            "threads": threads,
                            "contended": contended,
                            "runtime": deployed["runtime"],
                            **{k: v for k, v in deployed.items() if k != "runtime"},
                            "eager_baseline": eager,
                            "vs_eager": deployed["median_ms"] / eager["median_ms"],
                        }
                    )
                    print(
                        f"deployed {ref} via {deployed['runtime']} threads {threads}"
                        f" {'beside a trainer' if contended else 'no trainer':<16}"
                        f" median {deployed['median_ms']:7.2f} ms"
                        f"  p90 {deployed['p90_ms']:7.2f} ms"
                        f"  ({deployed['median_ms'] / eager['median_ms']:.2f}x eager"
                        f" {eager['median_ms']:.2f} ms)"
                    )
            finally:
                if trainer is not None:
                    trainer.kill()
                    trainer.wait()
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
    load_before = list(os.getloadavg())
    deployed = _deployed_path(args, args.budget)
    default_threads = INFERENCE_THREADS
    judged = [r for r in deployed if r["threads"] == default_threads]
    worst = max(judged, key=lambda r: r["median_ms"])
    best_default = min(r["median_ms"] for r in results if r["arch"] == "compact")
    baseline = next(r for r in results if r["arch"] == "resnet50" and r["form"] == "eager")
    summary = {
        "benchmark": "inference latency of one servo iteration (all cameras in one batch)",
        "input": [1, args.cameras, args.resolution, args.resolution, 3],
        "threads": args.threads,
        "cpu": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "load_average_before": load_before,
        "load_average_1min": os.getloadavg()[0],
        "torch": torch.__version__,
        "results": results,
        "deployed_regressor": deployed,
        "deployed_runtime": worst["runtime"],
        "judged_on": (
            f"the deployed path: Registry.load({worst['ref']!r}) default form,"
            f" {default_threads} thread(s) (the regressor's default), the worse median of"
            " no trainer and beside a trainer"
        ),
        "deployed_median_ms": worst["median_ms"],
        "deployed_vs_eager": worst["vs_eager"],
        "target_ms": TARGET_MS,
        "meets_target": worst["median_ms"] <= TARGET_MS,
        "default_best_form_median_ms": best_default,
        "baseline_resnet50_eager_median_ms": baseline["median_ms"],
        "speedup_vs_resnet50_eager": baseline["median_ms"] / worst["median_ms"],
        "paper_ms_laptop_cpu_resnet50": PAPER_MS,
    }
    args.out.write_text(json.dumps(summary, indent=1) + "\n")
    print(
        f"deployed path ({worst['runtime']}, {default_threads} thread(s)):"
        f" {worst['median_ms']:.2f} ms per iteration, {worst['vs_eager']:.2f}x eager"
        f" (target <= {TARGET_MS} ms: {'met' if summary['meets_target'] else 'NOT met'});"
        f" the fastest form of the compact model {best_default:.2f} ms; ResNet50 eager"
        f" {baseline['median_ms']:.1f} ms (paper: ~{PAPER_MS:.0f} ms on a laptop CPU);"
        f" load average {load_before[0]:.1f} -> {summary['load_average_1min']:.1f};"
        f" wrote {args.out}"
    )


if __name__ == "__main__":
    main()
