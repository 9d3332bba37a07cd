"""Training a component's regressor: MSE on ``y``, early stopping on the insertion split.

``train(dataset_dir, card="LED")`` reads a snapshot of the dataset, trains on
the ``train`` insertions of its stored split, validates on the ``val``
insertions after every epoch, stops when the val loss has not improved for
``patience`` epochs, and keeps the best checkpoint.  Settings come from the
card's ``[training]`` section; keyword overrides win.

While a collector keeps appending insertions to the same dataset, pass
``refresh=True``: before each epoch the snapshot moves forward and new
insertions join the training set (the validation set stays fixed for the run,
so early stopping compares like with like; insertions the stored split puts in
``val``/``test`` stay out).

Three disjoint sets of insertions: ``train`` fits the weights, ``val`` chooses
the best epoch (early stopping), and ``test`` — the card's ``test_fraction``
where the dataset stores no split — is evaluated once, after training, with
the kept checkpoint.  Nothing during training reads it, so it never stops or
steers a run, and its figure is the one the deploy gate compares with the
card's threshold (:mod:`models._gate`); the val figure, biased low by the
choice it made, is reported beside it.

Image perturbations (:mod:`vsdata.perturb`: the card's ``[training.perturb]`` or
``perturb=PerturbSettings.parse("glow,patch:0.1,noise:5")``) act on the fly on the
training crops only, before the augmentation, from a generator seeded by the run's seed;
validation and test crops are never perturbed.

Metrics: val and test RMSE of ``y``; val and test RMSE (mm) of the in-plane
error reconstructed from all cameras (the test one is the deploy figure); the
predict-zero baseline; and, as a contrast, the same figure for a model trained
and validated on a random *leaky* split of the samples, which mixes every
insertion into both sides and so flatters the model.  On simulated data whose
insertions record the simulator's truly centred TCP (extra
``true_success_tcp``), also ``val_true_rmse_mm``: the error against that truth
instead of the labels' position, and ``val_label_noise_rms_mm``, how far the
label positions themselves lie from it (a floor under the label figure: a few
microns for labels centred by probing, up to clearance/2 for raw success
positions; evaluation only, never used in training).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from models import _distributed, _gate
from models._data import SampleSet, choose_split, joins_training, leaky_rows, load_samples
from models._metrics import evaluate, predict_images
from models.architectures import DeployModule, RegressorNet, build_model, count_parameters
from models.augment import AugmentConfig, Augmenter
from models.errors import TrainingError
from models.preprocess import IMAGENET_MEAN, IMAGENET_STD, Preprocessing
from vsdata import Card, Dataset, DatasetInfo, load_card
from vsdata.errors import VsdataError
from vsdata.perturb import Perturber, PerturbSettings
from vsdata.progress import Progress

OPTIMIZERS = ("adamw", "adam")
SCHEDULES = ("cosine", "constant")


@dataclass(frozen=True)
class TrainConfig:
    """Every setting of a training run (recorded with the model)."""

    arch: str = "compact"
    arch_options: dict[str, Any] = field(default_factory=dict)
    learning_rate: float = 1e-3
    optimizer: str = "adamw"
    weight_decay: float = 1e-4
    schedule: str = "cosine"  # over max_epochs, or over max_seconds if that binds first
    warmup_epochs: float = 0.0  # a linear ramp of the learning rate from 0 over these epochs
    batch_size: int = 64
    max_epochs: int = 60
    patience: int = 12
    val_fraction: float = 0.2  # only when the dataset stores no split
    test_fraction: float = 0.1  # likewise; the test insertions decide the deploy gate
    seed: int = 0
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    # the paper's image perturbations (vsdata.perturb) on training crops only; None: none
    perturb: PerturbSettings | None = None
    pretrained: str | None = None  # local torchvision-format checkpoint (ResNet archs)
    max_seconds: float | None = None  # wall-clock budget of the main run
    leaky_contrast: bool = True
    refresh: bool = False
    threads: int | None = None  # torch threads; None: min(2, cpu count)
    ema_decay: float = 0.98  # per-step weight averaging for evaluation and checkpoints; 0: off
    device: str = "auto"  # auto (CUDA where torch sees a GPU), cpu or cuda; published on the CPU

    def __post_init__(self) -> None:
        problems = []
        if not (self.learning_rate > 0):
            problems.append(f"learning_rate must be positive, got {self.learning_rate!r}")
        if self.optimizer not in OPTIMIZERS:
            problems.append(
                f"optimizer must be one of {', '.join(OPTIMIZERS)}, got {self.optimizer!r}"
            )
        if self.schedule not in SCHEDULES:
            problems.append(
                f"schedule must be one of {', '.join(SCHEDULES)}, got {self.schedule!r}"
            )
        for name in ("batch_size", "max_epochs", "patience"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                problems.append(f"{name} must be a positive integer, got {value!r}")
        if not (0 < self.val_fraction < 1):
            problems.append(f"val_fraction must lie in (0, 1), got {self.val_fraction!r}")
        if not (0 <= self.test_fraction < 1):
            problems.append(f"test_fraction must lie in [0, 1), got {self.test_fraction!r}")
        elif 0 < self.val_fraction < 1 and self.val_fraction + self.test_fraction >= 1:
            problems.append(
                f"val_fraction + test_fraction must stay below 1, got"
                f" {self.val_fraction!r} + {self.test_fraction!r}"
            )
        if not (isinstance(self.warmup_epochs, int | float) and self.warmup_epochs >= 0):
            problems.append(f"warmup_epochs must be >= 0, got {self.warmup_epochs!r}")
        if self.max_seconds is not None and not (self.max_seconds > 0):
            problems.append(f"max_seconds must be positive, got {self.max_seconds!r}")
        if self.perturb is not None and not isinstance(self.perturb, PerturbSettings):
            problems.append(f"perturb must be PerturbSettings or None, got {self.perturb!r}")
        if not (0.0 <= self.ema_decay < 1.0):
            problems.append(f"ema_decay must lie in [0, 1), got {self.ema_decay!r}")
        if self.weight_decay < 0:
            problems.append(f"weight_decay must be >= 0, got {self.weight_decay!r}")
        if self.device not in _distributed.DEVICES:
            problems.append(
                f"device must be one of {', '.join(_distributed.DEVICES)}, got {self.device!r}"
            )
        if problems:
            raise TrainingError("bad training config: " + "; ".join(problems))

    @classmethod
    def from_card(cls, card: Card, **overrides: Any) -> TrainConfig:
        """The card's ``[training]`` settings with ``overrides`` (None values are ignored;
        ``perturb=False`` turns the card's ``[training.perturb]`` off)."""
        t = card.training
        values: dict[str, Any] = {
            "arch": t.arch,
            "learning_rate": t.learning_rate,
            "batch_size": t.batch_size,
            "max_epochs": t.max_epochs,
            "patience": t.patience,
            "val_fraction": t.val_fraction,
            "test_fraction": t.test_fraction,
            "seed": t.seed,
            "augment": AugmentConfig(
                translate=t.augment.translate,
                mirror=t.augment.mirror,
                colour_gain=t.augment.colour_gain,
            ),
            "perturb": t.perturb,
            "threads": t.cpus,
            "device": t.device,
        }
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise TrainingError(f"unknown training setting {unknown[0]!r}")
        values.update({k: v for k, v in overrides.items() if v is not None})
        if values["perturb"] is False:
            values["perturb"] = None
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        out = dataclasses.asdict(self)
        out["augment"] = self.augment.to_dict()
        out["perturb"] = self.perturb.to_dict() if self.perturb is not None else None
        return out


@dataclass
class TrainResult:
    """A trained model (best checkpoint, eval mode) and everything recorded about its training."""

    model: RegressorNet
    model_config: dict[str, Any]
    config: TrainConfig
    preprocessing: Preprocessing
    info: DatasetInfo
    component: str
    card: dict[str, Any]  # name, path, fingerprint, clearance_m, gate_threshold_m
    dataset: dict[str, Any]  # root, fingerprints, split, insertions used
    metrics: dict[str, Any]
    history: list[dict[str, float]]

    @property
    def gate_threshold(self) -> float:
        """The card's deploy-gate threshold, metres."""
        return float(self.card["gate_threshold_m"])

    @property
    def passes_gate(self) -> bool:
        """Whether the test in-plane RMSE is below the card's threshold (no test split: no)."""
        return _gate.passes(_gate.figure(self.metrics), self.gate_threshold * 1e3)

    def deploy_module(self) -> DeployModule:
        """The deployment form of the model (a copy, eval mode)."""
        return DeployModule(copy.deepcopy(self.model)).eval()


@contextmanager
def _threads(count: int | None) -> Iterator[None]:
    before = torch.get_num_threads()
    # unset: the environment's OMP_NUM_THREADS (a fleet worker's share), else min(2, cores)
    env = os.environ.get("OMP_NUM_THREADS", "")
    default = int(env) if env.isdigit() and int(env) > 0 else min(2, os.cpu_count() or 1)
    torch.set_num_threads(count or max(1, default))
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _resolve_card(card: Card | str | os.PathLike[str] | None, info: DatasetInfo) -> Card:
    try:
        resolved = card if isinstance(card, Card) else load_card(card or info.component)
    except VsdataError as exc:
        hint = "" if card else " (pass the card explicitly: --card NAME|FILE)"
        raise TrainingError(f"no card for component {info.component!r}: {exc}{hint}") from None
    if resolved.name != info.component:
        raise TrainingError(
            f"the dataset is of component {info.component!r} but the card is {resolved.name!r}"
        )
    return resolved


@dataclass(frozen=True)
class Validation:
    """A task's validation of one epoch: the loss that early stopping minimises, the
    figures of the epoch's record, the progress bar's and whether the gate's figure met it."""

    selection: float
    record: dict[str, float]
    bar: dict[str, float]
    meets_gate: bool


class RunTask(Protocol):
    """What a run's task decides (:class:`InPlaneTask`; :class:`models.pose.PoseTask`):
    its examples, its loss and its validation; the run does the rest (optimiser, schedule,
    weight average, early stopping, perturbations, devices and processes)."""

    outputs: int  # the head's outputs
    train_key: str  # the record's name of the mean training loss
    crop_side: float  # metres the images span, for translation augmentation

    def tensors(self, samples: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """uint8 images ``[N, 3, r, r]`` and their float32 labels ``[N]`` or ``[N, k]``."""
        ...

    def label_scale(self, samples: Any) -> float | tuple[float, ...]:
        """The head's label scale (one per output) from the training samples."""
        ...

    def loss(self, pred: torch.Tensor, target: torch.Tensor, net: RegressorNet) -> torch.Tensor:
        """The training loss of a batch."""
        ...

    def train_value(self, loss: float, net: RegressorNet) -> float:
        """A batch's loss in the unit the record reports."""
        ...

    def validate(self, net: nn.Module, samples: Any) -> Validation:
        """The epoch's validation on ``samples``."""
        ...

    def groups(self, samples: Any) -> int:
        """The groups (insertions, views) the training samples hold."""
        ...


class InPlaneTask:
    """The in-plane task: one example per crop, MSE on ``y``, the val figure in mm of the
    in-plane error reconstructed over the cameras."""

    outputs = 1
    train_key = "train_mse_y"

    def __init__(self, info: DatasetInfo, gate_mm: float | None) -> None:
        self.info, self.gate_mm, self.crop_side = info, gate_mm, info.crop_side
        self._scale: float | None = None  # the net's y_scale, read once (no device sync a step)

    def _y_scale(self, net: RegressorNet) -> float:
        if self._scale is None:
            self._scale = float(net.y_scale)
        return self._scale

    def tensors(self, samples: SampleSet) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-crop uint8 images ``[S*cams, 3, r, r]`` and labels ``[S*cams]``."""
        crops = torch.from_numpy(np.ascontiguousarray(samples.crops))
        s, c, r = crops.shape[0], crops.shape[1], crops.shape[2]
        images = crops.reshape(s * c, r, r, 3).permute(0, 3, 1, 2).contiguous()
        return images, torch.from_numpy(samples.labels.reshape(-1).copy())

    def label_scale(self, samples: SampleSet) -> float:
        """The RMS of the training labels (1 where they are all zero)."""
        labels = samples.labels.astype(np.float64)
        y_scale = float(np.sqrt(np.mean(labels**2))) if labels.size else 1.0
        return y_scale if y_scale > 0 else 1.0

    def loss(self, pred: torch.Tensor, target: torch.Tensor, net: RegressorNet) -> torch.Tensor:
        """MSE of ``y / y_scale``."""
        scale = self._y_scale(net)
        return nn.functional.mse_loss(pred / scale, target / scale)

    def train_value(self, loss: float, net: RegressorNet) -> float:
        """The loss as an MSE of ``y``."""
        scale = self._y_scale(net)
        return loss * scale * scale

    def validate(self, net: nn.Module, samples: SampleSet) -> Validation:
        """MSE of ``y`` (early stopping) and the in-plane RMSE (mm)."""
        val = evaluate(predict_images(net, samples.crops), samples, self.info)
        record = {"val_mse_y": val["mse_y"], "val_rmse_mm": val["rmse_mm"]}
        if "true_rmse_mm" in val:
            record["val_true_rmse_mm"] = val["true_rmse_mm"]
        meets = bool(self.gate_mm and val["rmse_mm"] < self.gate_mm)
        return Validation(
            val["mse_y"], record, {"val": val["mse_y"], "val_mm": val["rmse_mm"]}, meets
        )

    def groups(self, samples: SampleSet) -> int:
        """Insertions."""
        return len(samples.insertion_ids)


class _Run:
    """One optimisation run with early stopping (the main run, the leaky contrast, or a
    pose regressor's run: ``task``)."""

    def __init__(
        self,
        cfg: TrainConfig,
        info: DatasetInfo | None,
        train: Any,
        val: Any,
        label: str,
        progress: bool,
        gate_mm: float | None = None,
        task: RunTask | None = None,
    ) -> None:
        self.cfg, self.label, self.progress = cfg, label, progress
        if task is None:
            if info is None:
                raise TrainingError("an in-plane run needs the dataset's info")
            task = InPlaneTask(info, gate_mm)
        self.task: RunTask = task
        self.train_set, self.val_set = train, val
        # the initial weights come from torch's global generator, which torch seeds at
        # random in every process: without this a run's seed did not fix its start, and
        # the same training gave C1 a test RMSE of 0.053 mm once and 0.063 mm the next time
        torch.manual_seed(cfg.seed)
        self.net, self.model_config = build_model(
            cfg.arch,
            cfg.arch_options,
            y_scale=task.label_scale(train),
            pretrained=cfg.pretrained,
            outputs=task.outputs,
        )
        self.gen = torch.Generator().manual_seed(cfg.seed)
        # several processes of one model (torchrun): the order stays shared, the draws own
        self.replicas = _distributed.replicas()
        self.device = _distributed.resolve_device(cfg.device)
        self.augmenter = (
            Augmenter(cfg.augment, task.crop_side, self.replicas.generator(self.gen, cfg.seed))
            if cfg.augment.enabled
            else None
        )
        # perturbations draw from their own seeded generator (photographs segmented here,
        # so a bad folder fails before the first epoch)
        self.perturber = Perturber(cfg.perturb) if cfg.perturb is not None else None
        self.perturb_rng = np.random.default_rng([cfg.seed, 0x9E7, *self.replicas.rank_key])

    def add_training(self, extra: SampleSet) -> None:
        """Grow the training set (insertions appended while training)."""
        self.train_set = self.train_set.concat(extra)
        self.images, self.labels = self.task.tensors(self.train_set)

    def run(
        self, refresh: Any = None, on_epoch: Callable[[dict[str, float]], bool | None] | None = None
    ) -> dict[str, Any]:
        """Train to early stopping; returns the run's record (best epoch, history, timing)."""
        cfg, net = self.cfg, self.net
        # channels-last convolutions train ~20 % faster on this CPU
        net.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        net.to(self.device)
        forward = self.replicas.wrap(net)  # DistributedDataParallel with several processes
        torch.manual_seed(cfg.seed)
        self.images, self.labels = self.task.tensors(self.train_set)
        task = self.task
        opt_cls = torch.optim.AdamW if cfg.optimizer == "adamw" else torch.optim.Adam
        optimizer = opt_cls(net.parameters(), lr=cfg.learning_rate, weight_decay=cfg.weight_decay)
        history: list[dict[str, float]] = []
        best_loss, best_epoch, stale = math.inf, -1, 0
        # An exponential moving average of the weights (and BatchNorm statistics)
        # is what gets validated and kept: it smooths the epoch-to-epoch jitter
        # that a few val insertions would otherwise turn into a lucky pick.
        ema = (
            AveragedModel(net, multi_avg_fn=get_ema_multi_avg_fn(cfg.ema_decay), use_buffers=True)
            if cfg.ema_decay > 0
            else None
        )
        evaluated: nn.Module = ema.module if ema is not None else net
        best_state = copy.deepcopy(evaluated.state_dict())
        start = time.monotonic()
        train_seconds, images_seen, stop_reason = 0.0, 0, "max_epochs"
        steps_per_epoch = max(1, math.ceil(len(self.labels) / cfg.batch_size))
        total_steps, step = cfg.max_epochs * steps_per_epoch, 0
        warmup_steps = cfg.warmup_epochs * steps_per_epoch
        gate_seconds: float | None = None
        with Progress(cfg.max_epochs, self.label, unit="epoch", enabled=self.progress) as bar:
            for epoch in range(cfg.max_epochs):
                if refresh is not None and epoch > 0:
                    refresh(self)
                    steps_per_epoch = max(1, math.ceil(len(self.labels) / cfg.batch_size))
                net.train()
                t0 = time.monotonic()
                order = torch.randperm(len(self.labels), generator=self.gen)
                running, count = 0.0, 0
                for begin in range(0, len(order), cfg.batch_size):
                    idx = order[begin : begin + cfg.batch_size]
                    if self.replicas.too_small(len(idx)):  # BatchNorm needs two examples
                        continue
                    idx = self.replicas.shard(idx)
                    x = self.images[idx]
                    if self.perturber is not None:  # uint8 [B, r, r, 3] in and out
                        crops = self.perturber(x.permute(0, 2, 3, 1).numpy(), self.perturb_rng)
                        x = torch.from_numpy(crops).permute(0, 3, 1, 2)
                    x = x.float().div_(255.0)
                    y = self.labels[idx]
                    if self.augmenter is not None:
                        x, y = self.augmenter(x, y)
                    if cfg.schedule == "cosine" or step < warmup_steps:
                        lr = cfg.learning_rate * min(1.0, (step + 1) / max(warmup_steps, 1))
                        if cfg.schedule == "cosine":
                            frac = step / total_steps
                            if cfg.max_seconds:
                                elapsed = (time.monotonic() - start) / cfg.max_seconds
                                frac = max(frac, self.replicas.rank0_float(elapsed))
                            lr *= 0.5 * (1 + math.cos(math.pi * min(frac, 1.0)))
                        for group in optimizer.param_groups:
                            group["lr"] = lr
                    x = x.contiguous(memory_format=torch.channels_last).to(self.device)
                    loss = task.loss(forward(x), y.to(self.device), net)
                    optimizer.zero_grad(set_to_none=True)
                    loss.backward()
                    optimizer.step()
                    if ema is not None:
                        ema.update_parameters(net)
                    step += 1
                    running += task.train_value(loss.item(), net) * len(idx)
                    count += len(idx)
                train_seconds += time.monotonic() - t0
                images_seen += count
                val = task.validate(evaluated, self.val_set)
                record = {
                    "epoch": epoch + 1,
                    task.train_key: running / max(count, 1),
                    **val.record,
                    "learning_rate": optimizer.param_groups[0]["lr"],  # at the epoch's end
                    "seconds": time.monotonic() - start,
                    "train_insertions": task.groups(self.train_set),
                }
                history.append(record)
                if val.selection < best_loss:
                    best_loss, best_epoch, stale = val.selection, epoch + 1, 0
                    best_state = copy.deepcopy(evaluated.state_dict())
                else:
                    stale += 1
                bar.update(1, epoch=epoch + 1, train=record[task.train_key], **val.bar)
                # a report of the val curve (when the gate could first have been met); the
                # gate itself is decided on the test insertions after training
                if gate_seconds is None and val.meets_gate:
                    gate_seconds = record["seconds"]
                reason: str | None = None
                if stale >= cfg.patience:
                    reason = "early_stopping"
                elif on_epoch is not None and on_epoch(dict(record)):
                    reason = "callback"
                elif cfg.max_seconds and time.monotonic() - start >= cfg.max_seconds:
                    reason = "max_seconds"
                reason = self.replicas.rank0_stop(reason)  # the processes stop together
                if reason is not None:
                    stop_reason = reason
                    break
        net.load_state_dict(best_state)
        net.to(torch.device("cpu"))  # the published model loads on any machine
        net.to(memory_format=torch.contiguous_format)  # type: ignore[call-overload]
        net.eval()
        return {
            "history": history,
            "best_epoch": best_epoch,
            "epochs": len(history),
            "stop_reason": stop_reason,
            "seconds": time.monotonic() - start,
            "train_images_per_second": images_seen / train_seconds if train_seconds > 0 else 0.0,
            "seconds_to_gate": gate_seconds,
        }


def train(
    data: str | os.PathLike[str] | Dataset,
    *,
    card: Card | str | os.PathLike[str] | None = None,
    config: TrainConfig | None = None,
    progress: bool = True,
    on_epoch: Callable[[dict[str, float]], bool | None] | None = None,
    **overrides: Any,
) -> TrainResult:
    """Train the regressor of the dataset's component; see the module docstring.

    ``card`` defaults to the dataset's component; ``config`` defaults to the
    card's training settings with ``overrides`` (``arch=``, ``max_epochs=``,
    ``max_seconds=``, ``leaky_contrast=``, ``refresh=``, ...).  ``on_epoch``
    is called with each epoch's record of the main run (epoch, train and val
    loss, val mm, seconds); returning True stops training there.
    """
    try:
        dataset = data if isinstance(data, Dataset) else Dataset.open(data)
    except VsdataError as exc:
        raise TrainingError(f"cannot open the dataset: {exc}") from None
    info = dataset.info
    resolved = _resolve_card(card, info)
    cfg = config if config is not None else TrainConfig.from_card(resolved, **overrides)
    fingerprint_start = dataset.fingerprint()
    if cfg.refresh and _distributed.replicas().distributed:
        raise TrainingError("refresh cannot run on several processes (each would see its own data)")
    split = choose_split(dataset, cfg.val_fraction, cfg.seed, cfg.test_fraction)
    if not split.val:
        raise TrainingError(f"{dataset.root}: the split has no validation insertion")
    with _threads(cfg.threads):
        train_set = load_samples(dataset, split.train)
        val_set = load_samples(dataset, split.val)
        if len(train_set) < 2 or len(val_set) < 1:
            raise TrainingError(
                f"{dataset.root}: {len(train_set)} train and {len(val_set)} val samples; too few"
            )
        main = _Run(
            cfg,
            info,
            train_set,
            val_set,
            f"train {info.component}",
            progress,
            gate_mm=resolved.gate_threshold * 1e3,
        )
        known = set(dataset.insertion_ids)
        added: list[str] = []

        def refresh(run: _Run) -> None:
            try:
                dataset.refresh()
            except VsdataError:
                return  # a transient read problem: keep the current snapshot
            new = [i for i in dataset.insertion_ids if joins_training(i, dataset, known)]
            known.update(dataset.insertion_ids)
            if new:
                run.add_training(load_samples(dataset, new))
                added.extend(new)

        record = main.run(refresh if cfg.refresh else None, on_epoch)
        model = main.net
        val_metrics = evaluate(predict_images(model, val_set.crops), val_set, info)
        train_metrics = evaluate(predict_images(model, main.train_set.crops), main.train_set, info)
        metrics: dict[str, Any] = {
            "val_mse_y": val_metrics["mse_y"],
            "val_rmse_y": val_metrics["rmse_y"],
            "val_rmse_mm": val_metrics["rmse_mm"],
            "val_p95_mm": val_metrics["p95_mm"],
            "val_max_insertion_bias_mm": val_metrics["max_insertion_bias_mm"],
            "val_zero_rmse_mm": val_metrics["zero_rmse_mm"],
            "train_rmse_mm": train_metrics["rmse_mm"],
            "val_samples": len(val_set),
            "train_samples": len(main.train_set),
            "best_epoch": record["best_epoch"],
            "epochs": record["epochs"],
            "stop_reason": record["stop_reason"],
            "train_seconds": record["seconds"],
            "train_images_per_second": record["train_images_per_second"],
            "seconds_to_gate": record["seconds_to_gate"],
            "parameters": count_parameters(model),
            **_distributed.describe(main.replicas, main.device),
        }
        if "true_rmse_mm" in val_metrics:  # sim data: against the simulator's truth
            metrics["val_true_rmse_mm"] = val_metrics["true_rmse_mm"]
            metrics["val_label_noise_rms_mm"] = val_metrics["label_noise_rms_mm"]
        if split.test:  # once, with the kept checkpoint: it steered nothing above
            test_set = load_samples(dataset, split.test)
            test = evaluate(predict_images(model, test_set.crops), test_set, info)
            metrics.update(
                test_mse_y=test["mse_y"],
                test_rmse_y=test["rmse_y"],
                test_rmse_mm=test["rmse_mm"],
                test_p95_mm=test["p95_mm"],
                test_max_insertion_bias_mm=test["max_insertion_bias_mm"],
                test_zero_rmse_mm=test["zero_rmse_mm"],
                test_samples=len(test_set),
            )
            if "true_rmse_mm" in test:
                metrics["test_true_rmse_mm"] = test["true_rmse_mm"]
                metrics["test_label_noise_rms_mm"] = test["label_noise_rms_mm"]
        if cfg.leaky_contrast:
            metrics.update(_leaky_contrast(cfg, info, train_set.concat(val_set), progress))
    gate = resolved.gate_threshold
    metrics["gate_threshold_mm"] = gate * 1e3
    metrics["gate_split"] = _gate.GATE_SPLIT if split.test else None
    metrics["passes_gate"] = _gate.passes(_gate.figure(metrics), gate * 1e3)
    if not split.test:
        metrics["gate_note"] = _gate.NO_TEST_FIGURE
    return TrainResult(
        model=model,
        model_config=main.model_config,
        config=cfg,
        preprocessing=Preprocessing(
            resolution=info.resolution,
            n_cameras=info.n_cameras,
            crop_side=info.crop_side,
            mean=IMAGENET_MEAN,
            std=IMAGENET_STD,
        ),
        info=info,
        component=info.component,
        card={
            "name": resolved.name,
            "path": str(resolved.path),
            "fingerprint": resolved.fingerprint(),
            "clearance_m": resolved.clearance,
            "gate_threshold_m": gate,
            "gate_fraction": resolved.deploy.gate_fraction,
        },
        dataset={
            "root": str(Path(dataset.root).resolve()),
            "fingerprint": fingerprint_start,
            "fingerprint_after": dataset.fingerprint(),
            "source": info.source,
            "split_source": split.source,
            "train": list(split.train) + added,
            "val": list(split.val),
            "test": list(split.test),
            "appended_during_training": added,
        },
        metrics=metrics,
        history=record["history"],
    )


def _leaky_contrast(
    cfg: TrainConfig, info: DatasetInfo, pool: SampleSet, progress: bool
) -> dict[str, Any]:
    """Train and validate on a random split of all samples (every insertion on both sides)."""
    train_rows, val_rows = leaky_rows(len(pool), cfg.val_fraction, cfg.seed)
    leaky_cfg = dataclasses.replace(cfg, refresh=False, pretrained=cfg.pretrained)
    run = _Run(
        leaky_cfg, info, pool.subset(train_rows), pool.subset(val_rows), "leaky contrast", progress
    )
    record = run.run()
    val_set = pool.subset(val_rows)
    result = evaluate(predict_images(run.net, val_set.crops), val_set, info)
    return {
        "leaky_val_rmse_mm": result["rmse_mm"],
        "leaky_val_rmse_y": result["rmse_y"],
        "leaky_best_epoch": record["best_epoch"],
        "leaky_seconds": record["seconds"],
    }
