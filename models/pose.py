"""The pose regressor (Bateux et al. Sec. III-IV): one eye-in-hand view -> ``(c0tc, θu)``.

``train_pose("data/LED-pose", card="LED")`` trains, on a pose dataset (:mod:`vsdata`'s
``"task": "pose"``, ``vsdata build --source single-image``), any of the zoo's backbones
(compact, resnet18/50 with the torchvision-format checkpoint loader) with a 6-output
head: the same :class:`models.architectures.RegressorNet` and the same run as the
in-plane regressor (:class:`models.training._Run`: optimiser, cosine schedule, weight
average, early stopping on ``val``, perturbations, devices), with the pose's examples,
loss and figures (:class:`PoseTask`).  The registry stores it as ``LED-pose/N``.

**Units.**  The network's output, like the dataset's labels, is ``(c0tc, θu)`` in metres
and radians: the pose of the view's camera ``c`` in the reference camera ``c0``
(:mod:`vsdata.pose`).  The loss is the paper's Eq. 6 per view, averaged over the batch,

    ``L = ‖t̂ − t‖ + β ‖θû − θu‖``  with ``t`` in millimetres and ``θu`` in degrees,
    ``β = 10 mm/deg`` (:data:`BETA`),

which is the paper's ``β = 0.01`` for ``t`` in metres and rotation in degrees, times
1000 (the same minimiser; 1° of rotation error weighs as much as 10 mm of translation).
The head predicts each output divided by its training RMS (buffers of the net), so
its raw outputs stay near unit size.

**Figures** (:func:`pose_figures`, per split and draw): ``lateral`` is the RMSE of
``(tx, ty)`` — the axes of ``c0``'s image, parallel to the board, which looks along
``l`` — and ``depth`` of ``tz``, in mm; ``rz`` the RMSE of ``θu_z`` (the 4-DOF figures:
x, y, z, rz), ``tilt`` of ``(θu_x, θu_y)``, ``rotation`` the RMSE of the angle of
``R̂ᵀR`` (6-DOF), in degrees; ``*_zero_*`` the same for predicting ``r0`` (the spread).

**The gate** (:func:`pose_gate`): on the held-out (``test``) views of the fine draw —
the views neither training nor the choice of the epoch saw — the lateral RMSE below the
card's ``[eye_in_hand] gate_translation`` and the rotation RMSE below
``gate_rotation``; ``dof=6`` (default) gates on the 6-DOF rotation, ``dof=4`` on rz.
Both decisions are recorded (``passes_gate_6dof``, ``passes_gate_4dof``); depth is
reported, not gated (the card sets no threshold for it).

A pose model is not an in-plane one: :meth:`models.Registry.load` refuses it and
:meth:`models.Registry.load_pose` refuses an in-plane model (:class:`TaskError`).
"""

from __future__ import annotations

import copy
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from torch import nn

from models import _distributed
from models._gate import DOFS, card_gate, pose_gate
from models._metrics import predict_images
from models.architectures import PoseDeployModule, RegressorNet, count_parameters
from models.augment import AugmentConfig
from models.errors import InputError, TaskError, TrainingError
from models.preprocess import IMAGENET_MEAN, IMAGENET_STD
from models.regressor import INFERENCE_THREADS, Regressor
from models.training import TrainConfig, Validation, _resolve_card, _Run, _threads
from vsdata import Card, PoseDataset, PoseInfo
from vsdata.errors import VsdataError
from vsdata.pose import pose_from_vector, rotation_from_thetau

TASK = "pose"
IN_PLANE = "in-plane"
BETA = 10.0
"""mm per degree: the loss's weight of the rotation error, the paper's 0.01 m/deg."""
FINE = "fine"
"""The draw whose held-out views decide the gate (all views where the dataset has none)."""
REGISTRY_SUFFIX = "-pose"
INPUT_LAYOUT = "uint8 RGB [B, r, r, 3], the eye-in-hand view (vsdata.single_image)"
FIGURES = (
    "lateral_rmse_mm",
    "depth_rmse_mm",
    "translation_rmse_mm",
    "rz_rmse_deg",
    "tilt_rmse_deg",
    "rotation_rmse_deg",
)


def registry_name(component: str) -> str:
    """The registry's name of a component's pose model (``LED`` -> ``LED-pose``)."""
    return component + REGISTRY_SUFFIX


# --- loss and figures ----------------------------------------------------------------
def pose_loss(pred: torch.Tensor, target: torch.Tensor, beta: float = BETA) -> torch.Tensor:
    """``mean(‖t̂ − t‖_mm + β ‖θû − θu‖_deg)`` of ``(c0tc, θu)`` batches ``[B, 6]`` given in
    metres and radians; ``β`` in mm per degree (see the module docstring)."""
    dt = (pred[:, :3] - target[:, :3]) * 1e3
    dr = (pred[:, 3:] - target[:, 3:]) * (180.0 / math.pi)
    return (torch.linalg.vector_norm(dt, dim=1) + beta * torch.linalg.vector_norm(dr, dim=1)).mean()


def _angles(pred: NDArray[np.float64], true: NDArray[np.float64]) -> NDArray[np.float64]:
    """The angle (radians) of ``R̂ᵀR`` for every row of ``θu`` pairs ``[S, 3]``."""
    out = np.empty(len(pred))
    for k, (a, b) in enumerate(zip(pred, true, strict=True)):
        rel = rotation_from_thetau(a).T @ rotation_from_thetau(b)
        out[k] = math.acos(max(-1.0, min(1.0, 0.5 * (float(np.trace(rel)) - 1.0))))
    return out


def pose_figures(pred: ArrayLike, labels: ArrayLike, beta: float = BETA) -> dict[str, float]:
    """RMSE figures of predicted against true ``(c0tc, θu)`` ``[S, 6]`` (metres, radians);
    names and units in the module docstring.  Empty input: ``{}``."""
    p = np.asarray(pred, dtype=np.float64).reshape(-1, 6)
    y = np.asarray(labels, dtype=np.float64).reshape(-1, 6)
    if len(y) == 0:
        return {}

    def table(est: NDArray[np.float64]) -> dict[str, float]:
        dt = (est[:, :3] - y[:, :3]) * 1e3
        dr = np.degrees(est[:, 3:] - y[:, 3:])
        angle = np.degrees(_angles(est[:, 3:], y[:, 3:]))
        return {
            "lateral_rmse_mm": float(np.sqrt(np.mean(np.sum(dt[:, :2] ** 2, axis=1)))),
            "depth_rmse_mm": float(np.sqrt(np.mean(dt[:, 2] ** 2))),
            "translation_rmse_mm": float(np.sqrt(np.mean(np.sum(dt**2, axis=1)))),
            "rz_rmse_deg": float(np.sqrt(np.mean(dr[:, 2] ** 2))),
            "tilt_rmse_deg": float(np.sqrt(np.mean(np.sum(dr[:, :2] ** 2, axis=1)))),
            "rotation_rmse_deg": float(np.sqrt(np.mean(angle**2))),
            "loss": float(np.mean(np.linalg.norm(dt, axis=1) + beta * np.linalg.norm(dr, axis=1))),
        }

    out = table(p)
    zero = table(np.zeros_like(y))
    out.update({k.replace("_rmse_", "_zero_rmse_"): zero[k] for k in FIGURES})
    out["lateral_p95_mm"] = float(
        np.percentile(np.linalg.norm((p[:, :2] - y[:, :2]) * 1e3, axis=1), 95)
    )
    out["views"] = float(len(y))
    return out


# --- data --------------------------------------------------------------------------------
@dataclass(frozen=True)
class PoseSamples:
    """Views of a pose dataset in memory: images, labels ``(c0tc, θu)`` and draw indices."""

    images: NDArray[np.uint8]  # [S, r, r, 3]
    labels: NDArray[np.float32]  # [S, 6], metres and radians
    draw: NDArray[np.uint8]  # [S]

    def __len__(self) -> int:
        return int(self.labels.shape[0])

    def of_draw(self, draw: int | None) -> PoseSamples:
        """The views of draw ``draw`` (None: all)."""
        if draw is None:
            return self
        rows = np.flatnonzero(self.draw == draw)
        return PoseSamples(self.images[rows], self.labels[rows], self.draw[rows])


def load_views(dataset: PoseDataset, ids: Sequence[str]) -> PoseSamples:
    """The views ``ids`` of ``dataset`` (copied out of the memory maps)."""
    try:
        idx = dataset.indices(ids)
        return PoseSamples(
            dataset.images(idx),
            np.ascontiguousarray(dataset.labels[idx], dtype=np.float32),
            np.ascontiguousarray(dataset.draw[idx]),
        )
    except VsdataError as exc:
        raise TrainingError(f"cannot read the dataset: {exc}") from None


def gate_draw(info: PoseInfo) -> int | None:
    """The index of the fine draw, or None (every draw) where the dataset has none."""
    names = [str(d["name"]) for d in info.draws]
    return names.index(FINE) if FINE in names else None


def predict_views(net: nn.Module, images: NDArray[np.uint8]) -> NDArray[np.float32]:
    """``(c0tc, θu)`` ``[S, 6]`` of views ``uint8 [S, r, r, 3]`` (eval mode, no gradients)."""
    out: NDArray[np.float32] = predict_images(net, images[:, None])[:, 0]
    return out


# --- the run's task ------------------------------------------------------------------------
class PoseTask:
    """The pose task of a run (:class:`models.training.RunTask`): one example per view, the
    paper's loss, early stopping on the val views' loss, the gate's figures on the fine
    draw's val views for the record."""

    outputs = 6
    train_key = "train_loss"
    crop_side = 1.0  # unused: no translation augmentation of a pose (it changes the label)

    def __init__(self, beta: float, gate: tuple[float, float], dof: int, fine: int | None):
        self.beta, self.gate, self.dof, self.fine = beta, gate, dof, fine

    def tensors(self, samples: PoseSamples) -> tuple[torch.Tensor, torch.Tensor]:
        """uint8 images ``[S, 3, r, r]`` and labels ``[S, 6]``."""
        images = torch.from_numpy(np.ascontiguousarray(samples.images))
        return images.permute(0, 3, 1, 2).contiguous(), torch.from_numpy(samples.labels.copy())

    def label_scale(self, samples: PoseSamples) -> tuple[float, ...]:
        """Each output's RMS over the training views (1 where it is zero)."""
        labels = samples.labels.astype(np.float64)
        rms = np.sqrt(np.mean(labels**2, axis=0)) if len(labels) else np.ones(6)
        return tuple(float(v) if v > 0 else 1.0 for v in rms)

    def loss(self, pred: torch.Tensor, target: torch.Tensor, net: RegressorNet) -> torch.Tensor:
        """:func:`pose_loss`."""
        return pose_loss(pred, target, self.beta)

    def train_value(self, loss: float, net: RegressorNet) -> float:
        """The loss as it is (mm + β deg)."""
        return loss

    def validate(self, net: nn.Module, samples: PoseSamples) -> Validation:
        """The val views' loss (early stopping) and the fine draw's gate figures."""
        pred = predict_views(net, samples.images)
        every = pose_figures(pred, samples.labels, self.beta)
        rows = np.flatnonzero(samples.draw == self.fine) if self.fine is not None else None
        fine = every if rows is None else pose_figures(pred[rows], samples.labels[rows], self.beta)
        record = {"val_loss": every["loss"]}
        record.update({f"val_gate_{k}": fine[k] for k in FIGURES if k in fine})
        decision = pose_gate(fine, *self.gate, dof=self.dof)
        bar = {
            "val": every["loss"],
            "lat_mm": fine.get("lateral_rmse_mm", math.nan),
            "rot_deg": fine.get("rotation_rmse_deg", math.nan),
        }
        return Validation(every["loss"], record, bar, decision.passed)

    def groups(self, samples: PoseSamples) -> int:
        """Views (each its own group)."""
        return len(samples)


# --- training ------------------------------------------------------------------------------
@dataclass(frozen=True)
class PosePreprocessing:
    """What a pose model's input must be: the dataset's ``r x r`` views of the eye-in-hand
    camera, whose intrinsics ``K_view`` and reference plane it was trained with."""

    resolution: int
    K_view: tuple[tuple[float, ...], ...]
    mean: tuple[float, float, float] = IMAGENET_MEAN
    std: tuple[float, float, float] = IMAGENET_STD
    layout: str = INPUT_LAYOUT

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {
            "task": TASK,
            "resolution": self.resolution,
            "K_view": [list(row) for row in self.K_view],
            "mean": list(self.mean),
            "std": list(self.std),
            "layout": self.layout,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PosePreprocessing:
        """Inverse of :meth:`to_dict` (:class:`TaskError` for an in-plane record)."""
        if data.get("task") != TASK:
            raise TaskError("the preprocessing record is an in-plane model's, not a pose model's")
        try:
            mean = [float(v) for v in data["mean"]]
            std = [float(v) for v in data["std"]]
            return cls(
                resolution=int(data["resolution"]),
                K_view=tuple(tuple(float(v) for v in row) for row in data["K_view"]),
                mean=(mean[0], mean[1], mean[2]),
                std=(std[0], std[1], std[2]),
                layout=str(data.get("layout", INPUT_LAYOUT)),
            )
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise InputError(f"malformed pose preprocessing record: {exc!r}") from None


@dataclass
class PoseTrainResult:
    """A trained pose model (best checkpoint, eval mode) and everything recorded about it."""

    model: RegressorNet
    model_config: dict[str, Any]
    config: TrainConfig
    beta: float
    dof: int
    preprocessing: PosePreprocessing
    info: PoseInfo
    component: str  # the card's name; the registry's is registry_name
    card: dict[str, Any]
    dataset: dict[str, Any]
    metrics: dict[str, Any]
    history: list[dict[str, float]]
    task: str = TASK

    @property
    def registry_name(self) -> str:
        """``COMPONENT-pose``."""
        return registry_name(self.component)

    @property
    def passes_gate(self) -> bool:
        """Whether the fine draw's test views pass the card's pose gate (``dof``)."""
        return bool(self.metrics.get("passes_gate"))

    def deploy_module(self) -> PoseDeployModule:
        """The deployment form (a copy, eval mode): views -> ``(c0tc, θu)``."""
        return PoseDeployModule(copy.deepcopy(self.model)).eval()

    def training_record(self) -> dict[str, Any]:
        """The run's settings, the pose's own included (loss, units, β, dof)."""
        return {
            **self.config.to_dict(),
            "task": TASK,
            "loss": "mean(|t_hat - t| + beta |thetau_hat - thetau|), t in mm, thetau in deg",
            "beta_mm_per_deg": self.beta,
            "beta_paper_m_per_deg": self.beta * 1e-3,
            "dof": self.dof,
        }


def _card_pose_defaults(card: Card, overrides: dict[str, Any]) -> None:
    """The card's ``[eye_in_hand]`` training keys where ``overrides`` leaves them open: its
    ``learning_rate`` and ``warmup_epochs``, and its ``keypoints`` as the compact backbone's
    option (another architecture, or ``arch_options`` given, takes none)."""
    eye = card.eye_in_hand
    if eye is None:
        return
    if overrides.get("learning_rate") is None and eye.learning_rate is not None:
        overrides["learning_rate"] = eye.learning_rate
    if overrides.get("warmup_epochs") is None and eye.warmup_epochs:
        overrides["warmup_epochs"] = eye.warmup_epochs
    arch = overrides.get("arch") or card.training.arch
    if eye.keypoints and arch == "compact" and not overrides.get("arch_options"):
        overrides["arch_options"] = {"keypoints": eye.keypoints}


def _gate_metrics(figures: dict[str, float], prefix: str) -> dict[str, float]:
    return {f"{prefix}_{k}": figures[k] for k in figures if k != "views"}


def train_pose(
    data: str | os.PathLike[str] | PoseDataset,
    *,
    card: Card | str | os.PathLike[str] | None = None,
    config: TrainConfig | None = None,
    beta: float = BETA,
    dof: int = 6,
    progress: bool = True,
    on_epoch: Callable[[dict[str, float]], bool | None] | None = None,
    **overrides: Any,
) -> PoseTrainResult:
    """Train the pose regressor of a pose dataset's component; see the module docstring.

    ``card`` defaults to the dataset's component and must have ``[eye_in_hand]``;
    ``config`` defaults to the card's ``[training]`` with ``overrides`` (``arch=``,
    ``arch_options=``, ``max_epochs=``, ``max_seconds=``, ``pretrained=``, ``perturb=``,
    ...) and the ``[eye_in_hand]`` keys ``learning_rate``, ``warmup_epochs`` and
    ``keypoints`` where the overrides leave them open, its augmentation reduced to the
    colour gains (a shift or mirror of the view changes its pose).  The dataset's stored
    split decides: ``train`` fits, ``val`` stops early, the fine draw's ``test`` views
    give the gate's figures.
    """
    if not (isinstance(beta, int | float) and math.isfinite(beta) and beta >= 0):
        raise TrainingError(f"beta must be a finite number >= 0 (mm per degree), got {beta!r}")
    if dof not in DOFS:
        raise TrainingError(f"dof must be 4 or 6, got {dof!r}")
    try:
        dataset = data if isinstance(data, PoseDataset) else PoseDataset.open(data)
    except VsdataError as exc:
        raise TrainingError(f"cannot open the pose dataset: {exc}") from None
    info = dataset.info
    resolved = _resolve_card(card, info)  # type: ignore[arg-type]
    gate = card_gate(resolved)
    if config is None:
        _card_pose_defaults(resolved, overrides)
        overrides.setdefault("leaky_contrast", False)
        if "augment" not in overrides or overrides["augment"] is None:
            overrides["augment"] = AugmentConfig(colour_gain=resolved.training.augment.colour_gain)
        config = TrainConfig.from_card(resolved, **overrides)
    cfg = config
    if cfg.augment.translate > 0 or cfg.augment.mirror:
        raise TrainingError(
            "a pose model takes no translation or mirror augmentation (either changes the"
            " view's pose); colour gains only"
        )
    if cfg.refresh:
        raise TrainingError("refresh does not apply to a pose dataset (it is built whole)")
    splits = dataset.splits
    if not splits.get("train") or not splits.get("val"):
        raise TrainingError(
            f"{dataset.root}: the pose dataset stores no train and val views"
            " (vsdata build --source single-image --val/--test)"
        )
    fine = gate_draw(info)
    fingerprint = dataset.fingerprint()
    with _threads(cfg.threads):
        train_set = load_views(dataset, splits["train"])
        val_set = load_views(dataset, splits["val"])
        test_set = load_views(dataset, splits.get("test", []))
        if len(train_set) < 2:
            raise TrainingError(f"{dataset.root}: {len(train_set)} train views; too few")
        task = PoseTask(float(beta), gate, dof, fine)
        run = _Run(
            cfg, None, train_set, val_set, f"train {registry_name(info.component)}", progress,
            task=task,
        )  # fmt: skip
        record = run.run(None, on_epoch)
        model = run.net
        names = [str(d["name"]) for d in info.draws]
        figures: dict[str, dict[str, dict[str, float]]] = {}
        for split, samples in (("train", train_set), ("val", val_set), ("test", test_set)):
            pred = predict_views(model, samples.images) if len(samples) else np.zeros((0, 6))
            per = {"all": pose_figures(pred, samples.labels, beta)}
            for k, name in enumerate(names):
                rows = np.flatnonzero(samples.draw == k)
                per[name] = pose_figures(pred[rows], samples.labels[rows], beta)
            figures[split] = per
    draw_name = names[fine] if fine is not None else "all"
    gate_figures = figures["test"][draw_name]
    decision = pose_gate(gate_figures, *gate, dof=dof)
    metrics: dict[str, Any] = {
        "task": TASK,
        **_gate_metrics(figures["val"][draw_name], "val"),
        **_gate_metrics(gate_figures, "test"),
        "val_loss": figures["val"]["all"].get("loss"),
        "train_loss": figures["train"]["all"].get("loss"),
        "figures": figures,
        "gate_draw": draw_name,
        "gate_split": "test" if gate_figures else None,
        "gate_views": int(gate_figures.get("views", 0)),
        "gate_translation_mm": gate[0],
        "gate_rotation_deg": gate[1],
        "gate_dof": dof,
        "passes_gate": decision.passed,
        "passes_gate_4dof": decision.passed_4dof,
        "passes_gate_6dof": decision.passed_6dof,
        "beta_mm_per_deg": float(beta),
        "train_samples": len(train_set),
        "val_samples": len(val_set),
        "test_samples": len(test_set),
        "best_epoch": record["best_epoch"],
        "epochs": record["epochs"],
        "stop_reason": record["stop_reason"],
        "train_seconds": record["seconds"],
        "train_images_per_second": record["train_images_per_second"],
        "seconds_to_gate": record["seconds_to_gate"],
        "parameters": count_parameters(model),
        **_distributed.describe(run.replicas, run.device),
    }
    if not gate_figures:
        metrics["gate_note"] = f"no test views of the {draw_name} draw: the gate cannot pass"
    return PoseTrainResult(
        model=model,
        model_config=run.model_config,
        config=cfg,
        beta=float(beta),
        dof=dof,
        preprocessing=PosePreprocessing(
            resolution=info.resolution,
            K_view=tuple(tuple(float(v) for v in row) for row in info.K_view),
        ),
        info=info,
        component=info.component,
        card={
            "name": resolved.name,
            "path": str(resolved.path),
            "fingerprint": resolved.fingerprint(),
            "gate_translation_mm": gate[0],
            "gate_rotation_deg": gate[1],
        },
        dataset={
            "root": str(Path(dataset.root).resolve()),
            "fingerprint": fingerprint,
            "source": info.source,
            "split_source": "stored (views, within each draw)",
            "draws": [dict(d) for d in info.draws],
            "train": len(splits["train"]),
            "val": len(splits["val"]),
            "test": len(splits.get("test", [])),
        },
        metrics=metrics,
        history=record["history"],
    )


# --- deployment --------------------------------------------------------------------------
class PoseRegressor(Regressor):
    """A loaded pose model: the eye-in-hand view ``uint8 [r, r, 3]`` (or ``[B, r, r, 3]``)
    -> ``(c0tc, θu)`` ``[6]`` (or ``[B, 6]``), metres and radians; :meth:`pose` gives
    ``c0Tc``.  Not an in-plane regressor: :meth:`in_plane_error` refuses."""

    def __init__(
        self,
        module: Any,
        preprocessing: PosePreprocessing,
        metadata: dict[str, Any],
        *,
        threads: int | None = INFERENCE_THREADS,
        form: str | None = None,
    ) -> None:
        super().__init__(module, preprocessing, metadata, threads=threads, form=form)  # type: ignore[arg-type]
        self.pose_preprocessing = preprocessing

    @property
    def n_cameras(self) -> int:
        """One: the eye-in-hand camera."""
        return 1

    @property
    def resolution(self) -> int:
        """Side of the views, px."""
        return self.pose_preprocessing.resolution

    def _check(self, crops: ArrayLike) -> tuple[NDArray[np.uint8], bool]:
        arr = np.asarray(crops)
        if arr.dtype != np.uint8:
            raise InputError(f"views must be uint8, got {arr.dtype}")
        single = arr.ndim == 3
        if single:
            arr = arr[None]
        r = self.resolution
        if arr.ndim != 4 or arr.shape[1:] != (r, r, 3):
            raise InputError(
                f"views must have shape [r, r, 3] or [B, r, r, 3] = [B, {r}, {r}, 3],"
                f" got {list(np.shape(crops))}"
            )
        if not arr.flags.c_contiguous or not arr.flags.writeable:
            arr = np.array(arr, order="C")
        return arr, single

    def pose(self, views: ArrayLike) -> NDArray[np.float64]:
        """``c0Tc`` ``[4, 4]`` (or ``[B, 4, 4]``) of the view(s)."""
        out = np.asarray(self.predict(views), dtype=np.float64)
        if out.ndim == 1:
            return pose_from_vector(out)
        return np.stack([pose_from_vector(v) for v in out])

    def in_plane_error(self, crops: ArrayLike, **_: Any) -> NDArray[np.float64]:
        """Refused: a pose model gives no in-plane error."""
        raise TaskError(f"{self.ref} is a pose model; it gives (c0tc, thetau), no in-plane error")

    def __repr__(self) -> str:
        m = self.metrics
        lat, rot = m.get("test_lateral_rmse_mm"), m.get("test_rotation_rmse_deg")
        figure = (
            f", test lateral {lat:.3f} mm, rotation {rot:.3f} deg"
            if isinstance(lat, float) and isinstance(rot, float)
            else ""
        )
        return f"PoseRegressor({self.ref}, {self.metadata.get('arch', '?')}, {self.form}{figure})"


def pose_regressor_from_training(result: PoseTrainResult) -> PoseRegressor:
    """A :class:`PoseRegressor` of a model straight from :func:`train_pose` (not published)."""
    meta = {
        "task": TASK,
        "component": result.registry_name,
        "arch": result.config.arch,
        "metrics": result.metrics,
    }
    return PoseRegressor(result.deploy_module(), result.preprocessing, meta)


EVAL_BATCH = 256


def evaluate_pose(
    regressor: PoseRegressor, dataset: PoseDataset, split: str | None = None
) -> dict[str, Any]:
    """A loaded pose model's figures on a pose dataset's held-out views (``test`` if stored,
    else ``val``; or ``split``), per draw and over all, run as the registry deploys it."""
    if regressor.resolution != dataset.info.resolution:
        raise InputError(
            f"{regressor.ref} takes {regressor.resolution} px views, the dataset holds"
            f" {dataset.info.resolution} px"
        )
    if regressor.component != registry_name(dataset.info.component):
        raise InputError(
            f"{regressor.ref} is not a pose model of {dataset.info.component!r}"
            f" (expected {registry_name(dataset.info.component)})"
        )
    stored = dataset.splits
    names = [split] if split else ["test", "val"]
    chosen = next((n for n in names if stored.get(n)), None)
    if chosen is None:
        raise InputError(f"{dataset.root}: stores no {' or '.join(names)} views to evaluate on")
    try:
        samples = load_views(dataset, stored[chosen])
    except TrainingError as exc:
        raise InputError(str(exc)) from None
    pred = np.concatenate(
        [
            regressor.predict(samples.images[k : k + EVAL_BATCH])
            for k in range(0, len(samples), EVAL_BATCH)
        ]
    )
    draws = {"all": pose_figures(pred, samples.labels)}
    for k, d in enumerate(dataset.info.draws):
        rows = np.flatnonzero(samples.draw == k)
        draws[str(d["name"])] = pose_figures(pred[rows], samples.labels[rows])
    return {
        "ref": regressor.ref,
        "form": regressor.form,
        "dataset": str(dataset.root),
        "split": chosen,
        "draws": draws,
    }
