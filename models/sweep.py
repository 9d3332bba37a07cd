"""``vszoo sweep``: train every (architecture, seed) variant of a component and publish them all.

``vszoo sweep --data D --card LED --seeds 0-7 --archs compact,resnet18 [--ray ADDRESS]``
trains each variant (as a Ray task with ``--ray``: ``num_cpus`` the card's
``[training] cpus``, default 1, ``num_gpus`` 1 where the architecture wants a GPU and the
cluster has one; else one after another in this process), publishes every variant to the
one registry (each task publishes itself: the registry's lock holds across the machines
that share it, :mod:`models.registry`), and points ``candidate`` at the variant with the
lowest validation in-plane RMSE.  The test figure, which decides the deploy gate, is
reported beside it but chooses nothing.  The table of all variants goes to stdout, or JSON
with ``--json``.  A variant that fails is a row with its error (exit 1); the others go on.

The leaky-split contrast is not run (a report, not a decision).  Every task's process gets
the thread settings of :func:`vsdata.fleet.thread_env` before torch loads.
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from models.errors import ModelsError, RegistryError

CANDIDATE = "candidate"


def parse_seeds(text: str) -> list[int]:
    """``0-7``, ``0,3,5`` or ``0-3,9`` as a sorted list of distinct seeds >= 0."""
    seeds: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        try:
            if "-" in part:
                lo, hi = (int(x) for x in part.split("-", 1))
                if lo > hi:
                    raise ValueError
                seeds.update(range(lo, hi + 1))
            else:
                seeds.add(int(part))
        except ValueError:
            raise ModelsError(f"--seeds: {part!r} is not a seed or a range A-B, e.g. 0-7") from None
    if not seeds or min(seeds) < 0:
        raise ModelsError(f"--seeds: {text!r} gives no seeds >= 0")
    return sorted(seeds)


def parse_archs(text: str) -> list[str]:
    """A comma-separated list of known architectures."""
    from models.architectures import ARCHITECTURES

    archs = [a.strip() for a in text.split(",") if a.strip()]
    unknown = [a for a in archs if a not in ARCHITECTURES]
    if unknown or not archs:
        raise ModelsError(
            f"--archs: unknown architecture {unknown[0] if unknown else text!r}"
            f" (known: {', '.join(sorted(ARCHITECTURES))})"
        )
    return list(dict.fromkeys(archs))


def train_variant(
    data: str, card: str, registry: str, arch: str, seed: int, overrides: dict[str, Any]
) -> dict[str, Any]:
    """Train and publish one variant (no alias); its row.  Runs in a Ray task or here."""
    from models.registry import Registry
    from models.training import train

    began = time.monotonic()
    row: dict[str, Any] = {"arch": arch, "seed": seed, "host": socket.gethostname()}
    try:
        result = train(
            data,
            card=card,
            progress=False,
            arch=arch,
            seed=seed,
            leaky_contrast=False,
            **overrides,
        )
        published = Registry(registry).publish(result, alias=None)
    except Exception as exc:  # one variant's failure is its row; the sweep goes on
        row.update(error=f"{type(exc).__name__}: {str(exc).strip().splitlines()[0]}")
        row["seconds"] = time.monotonic() - began
        return row
    m = result.metrics
    row.update(
        ref=published.ref,
        val_rmse_mm=m.get("val_rmse_mm"),
        test_rmse_mm=m.get("test_rmse_mm"),
        passes_gate=m.get("passes_gate"),
        epochs=m.get("epochs"),
        device=m.get("device"),
        threads=os.environ.get("OMP_NUM_THREADS"),
        seconds=time.monotonic() - began,
    )
    return row


def _registry_problem(root: str) -> str | None:
    """None where this machine can publish to ``root``, else why not (a node check)."""
    from models.registry import Registry

    try:
        Registry(root).check_writable()
    except RegistryError as exc:
        return str(exc)
    return None


def sweep(
    data: str,
    card: str,
    registry: str,
    archs: Sequence[str],
    seeds: Sequence[int],
    overrides: dict[str, Any],
    *,
    ray_address: str | None = None,
    cpus: int | None = None,
    log: Any = None,
) -> dict[str, Any]:
    """Train, publish and rank every variant; ``candidate`` to the best val.  See the module."""
    from models import _distributed
    from models.registry import Registry
    from vsdata.cards import load_card

    resolved = load_card(card)
    threads = cpus or resolved.training.cpus or 1
    device = overrides.get("device") or resolved.training.device
    variants = [(a, s) for a in archs for s in seeds]
    began = time.monotonic()
    if ray_address is None:
        Registry(registry).check_writable()
        rows = [train_variant(data, card, registry, a, s, overrides) for a, s in variants]
    else:
        from vsdata.fleet import check_nodes, connect, worker_env

        with connect(ray_address) as cluster:
            check_nodes(cluster, _registry_problem, registry)
            task = cluster.ray.remote(max_calls=1)(train_variant)
            refs = []
            for a, s in variants:
                gpus = 1 if _distributed.wants_gpu(a, device) and cluster.gpus >= 1 else 0
                refs.append(
                    task.options(
                        num_cpus=threads,
                        num_gpus=gpus,
                        runtime_env={"env_vars": worker_env(threads)},
                    ).remote(data, card, registry, a, s, overrides)
                )
            rows = []
            for (a, s), ref in zip(variants, refs, strict=True):
                try:
                    rows.append(cluster.ray.get(ref))
                except Exception as exc:  # a task that died (its worker lost): its row
                    from vsdata.fleet import first_line

                    rows.append({"arch": a, "seed": s, "error": first_line(exc)})
                if log is not None:
                    log(_line(rows[-1]))
    done = [r for r in rows if r.get("ref") and r.get("val_rmse_mm") is not None]
    best = min(done, key=lambda r: r["val_rmse_mm"]) if done else None
    if best is not None:
        Registry(registry).promote(best["ref"], CANDIDATE)
    for r in rows:
        r["candidate"] = best is not None and r is best
    return {
        "data": str(Path(data)),
        "card": resolved.name,
        "registry": str(registry),
        "ray": ray_address,
        "cpus_per_variant": threads,
        "variants": rows,
        "candidate": None if best is None else best["ref"],
        "failed": [f"{r['arch']}/seed {r['seed']}" for r in rows if r.get("error")],
        "wall_seconds": time.monotonic() - began,
    }


def _mm(value: Any) -> str:
    return f"{value:.4f}" if isinstance(value, int | float) else "-"


def _line(r: dict[str, Any]) -> str:
    if r.get("error"):
        return f"{r['arch']} seed {r['seed']}: failed: {r['error']}"
    return f"{r['arch']} seed {r['seed']}: {r['ref']} val {_mm(r.get('val_rmse_mm'))} mm"


def render(summary: dict[str, Any]) -> str:
    """The table of all variants (the candidate marked)."""
    lines = [
        f"{'ARCH':<10} {'SEED':>4} {'REF':<12} {'VAL mm':>8} {'TEST mm':>8} {'GATE':<5}"
        f" {'EPOCHS':>6} {'SECONDS':>8}  NOTE"
    ]
    for r in summary["variants"]:
        gate = "-" if r.get("passes_gate") is None else ("pass" if r["passes_gate"] else "fail")
        note = f"failed: {r['error']}" if r.get("error") else ""
        note = "candidate" if r.get("candidate") else note
        seconds = r.get("seconds")
        lines.append(
            f"{r['arch']:<10} {r['seed']:>4} {r.get('ref') or '-':<12}"
            f" {_mm(r.get('val_rmse_mm')):>8} {_mm(r.get('test_rmse_mm')):>8} {gate:<5}"
            f" {r.get('epochs') or '-':>6} {f'{seconds:.0f}' if seconds else '-':>8}  {note}"
        )
    lines.append(
        f"candidate: {summary['candidate'] or 'none'} (lowest val in-plane RMSE);"
        f" {len(summary['variants'])} variants in {summary['wall_seconds']:.0f} s"
        + (f"; failed: {', '.join(summary['failed'])}" if summary["failed"] else "")
    )
    return "\n".join(lines)
