"""Data-parallel training of one model over several processes: ``torch.distributed`` under
``torchrun``, and the device a training runs on.

``vszoo train --ddp N ...`` launches ``torchrun --standalone --nproc-per-node N -m
models.cli train ...`` (the same arguments less ``--ddp``; ``torchrun`` itself works as
well).  In each process :func:`init_from_env` joins the process group (gloo on the CPU,
NCCL on CUDA) from the variables torchrun sets, and :func:`replicas` tells the training
loop its rank:

- every process loads the whole dataset and draws the same order of samples each epoch
  (the run's seeded generator); a batch of the card's ``batch_size`` is split between
  the processes (rank ``k`` takes every ``N``-th sample), so the *effective* batch is the
  one-process batch, and ``DistributedDataParallel`` averages the gradients;
- augmentation and perturbations draw from per-rank generators (seed, rank), so the
  processes do not repeat each other's draws;
- BatchNorm's statistics are rank 0's (DDP broadcasts the buffers before each forward);
- decisions that depend on a clock or a callback (stop, the time-based learning-rate
  schedule) are rank 0's, broadcast, so the processes stay in step;
- only rank 0 publishes to the registry and prints.

Devices: ``auto`` trains on CUDA where torch sees a GPU, else on the CPU; the model is
moved back to the CPU before it is published, so the deployed artefact loads on any
machine.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch

from models.errors import TrainingError

DEVICES = ("auto", "cpu", "cuda")
GPU_ARCHS = ("resnet18", "resnet50")
"""Architectures that want a GPU where the cluster has one (Ray tasks ask ``num_gpus``)."""
STOP_REASONS = (None, "early_stopping", "callback", "max_seconds")


def resolve_device(device: str) -> torch.device:
    """The torch device of ``auto``, ``cpu`` or ``cuda`` (:class:`TrainingError` when
    ``cuda`` is asked and torch sees no GPU)."""
    if device not in DEVICES:
        raise TrainingError(f"device must be one of {', '.join(DEVICES)}, got {device!r}")
    if device == "cpu":
        return torch.device("cpu")
    if torch.cuda.is_available():
        local = int(os.environ.get("LOCAL_RANK", "0")) % max(1, torch.cuda.device_count())
        return torch.device("cuda", local)
    if device == "cuda":
        raise TrainingError(
            f"--device cuda: torch {torch.__version__} sees no GPU here (use auto or cpu)"
        )
    return torch.device("cpu")


def wants_gpu(arch: str, device: str) -> bool:
    """Whether a training of ``arch`` on ``device`` should ask a scheduler for a GPU:
    ``cuda`` always, ``auto`` for the ResNets (the compact CNN trains fast on a CPU)."""
    return device == "cuda" or (device == "auto" and arch in GPU_ARCHS)


@dataclass(frozen=True)
class Replicas:
    """This process's place among the processes training one model (1 of 1: alone)."""

    rank: int = 0
    world: int = 1

    @property
    def distributed(self) -> bool:
        return self.world > 1

    @property
    def rank_key(self) -> tuple[int, ...]:
        """Added to a seed where each rank must draw its own numbers (() when alone)."""
        return (0xDD9, self.rank) if self.distributed else ()

    def generator(self, shared: torch.Generator, seed: int) -> torch.Generator:
        """``shared`` alone; with several ranks a generator of (seed, rank) of its own, so
        that ``shared`` (the sample order) stays the same on every rank."""
        if not self.distributed:
            return shared
        return torch.Generator().manual_seed(
            (int(seed) * 1_000_003 + 7919 * (self.rank + 1)) % 2**62
        )

    def too_small(self, batch: int) -> bool:
        """A batch too small to split (BatchNorm needs two examples per rank)."""
        return batch < 2 * self.world

    def shard(self, idx: torch.Tensor) -> torch.Tensor:
        """This rank's share of a batch of sample indices (every world-th one)."""
        return idx[self.rank :: self.world] if self.distributed else idx

    def wrap(self, net: torch.nn.Module) -> torch.nn.Module:
        """The module to run forward and backward through (DDP with several ranks)."""
        if not self.distributed:
            return net
        from torch.nn.parallel import DistributedDataParallel

        device = next(net.parameters()).device
        ids = [device.index] if device.type == "cuda" else None
        return DistributedDataParallel(net, device_ids=ids)

    def rank0_float(self, value: float) -> float:
        """Rank 0's ``value`` on every rank."""
        if not self.distributed:
            return value
        import torch.distributed as dist

        t = torch.tensor([value], dtype=torch.float64, device=_comm_device())
        dist.broadcast(t, 0)
        return float(t.item())

    def rank0_stop(self, reason: str | None) -> str | None:
        """Rank 0's reason to stop (None: go on) on every rank."""
        if not self.distributed:
            return reason
        code = self.rank0_float(float(STOP_REASONS.index(reason)))
        return STOP_REASONS[int(code)]


def _comm_device() -> torch.device:
    import torch.distributed as dist

    if dist.get_backend() == "nccl":
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


def replicas() -> Replicas:
    """This process's :class:`Replicas`: from the process group where one is initialised."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1:
        return Replicas(dist.get_rank(), dist.get_world_size())
    return Replicas()


def launched() -> bool:
    """Whether torchrun started this process as one of several (``WORLD_SIZE`` > 1)."""
    return int(os.environ.get("WORLD_SIZE", "1") or 1) > 1


def init_from_env(device: str = "auto") -> Replicas:
    """Join the process group torchrun describes (gloo, or NCCL when training on CUDA)."""
    import torch.distributed as dist

    if not launched():
        return Replicas()
    if not dist.is_initialized():
        wanted = resolve_device(device)
        backend = "nccl" if wanted.type == "cuda" else "gloo"
        if wanted.type == "cuda":
            torch.cuda.set_device(wanted)
        dist.init_process_group(backend=backend)
    return replicas()


def shutdown() -> None:
    """Leave the process group, if this process joined one."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def launch(nproc: int, argv: Sequence[str], env: dict[str, str] | None = None) -> int:
    """Run ``vszoo train ARGV`` on ``nproc`` processes under torchrun; its exit code.

    torchrun is started as ``python -m torch.distributed.run`` of this interpreter, on one
    machine (``--standalone``: a free rendezvous port of its own).  Rank 0 prints and
    publishes; the others are quiet.  Every process gets ``threads`` = cores / ``nproc``
    (at least 1) through ``OMP_NUM_THREADS`` and ``OMP_WAIT_POLICY=PASSIVE``.
    """
    if nproc < 1:
        raise TrainingError(f"--ddp must be at least 1, got {nproc}")
    threads = max(1, (os.cpu_count() or 1) // nproc)
    child_env = dict(os.environ if env is None else env)
    from vsdata.fleet import thread_env

    for key, value in thread_env(threads).items():
        child_env.setdefault(key, value)
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        f"--nproc-per-node={nproc}",
        "-m",
        "models.cli",
        "train",
        *argv,
    ]
    return subprocess.run(cmd, env=child_env).returncode


def strip_ddp(argv: Sequence[str]) -> list[str]:
    """``argv`` without ``--ddp N`` / ``--ddp=N``."""
    out: list[str] = []
    skip = False
    for arg in argv:
        if skip:
            skip = False
            continue
        if arg == "--ddp":
            skip = True
            continue
        if arg.startswith("--ddp="):
            continue
        out.append(arg)
    return out


def describe(r: Replicas, device: torch.device) -> dict[str, Any]:
    """What the metrics record about where a model trained."""
    return {"device": device.type, "world_size": r.world, "threads": torch.get_num_threads()}
