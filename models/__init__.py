"""models: the model zoo of pegvs — regressor architectures, training, registry and export.

from models import Registry, train, load_regressor

result = train("data/LED", card="LED")              # early stopping on the insertion split
Registry("zoo").publish(result)                     # LED/1, alias candidate
Registry("zoo").promote("LED/1", "deployed")        # the gate (test split; force=True records it)
regressor = load_regressor("LED", registry="zoo")   # LED@deployed, sha256-checked, ONNX Runtime
y = regressor(crops)                                # uint8 [cams, r, r, 3] -> y [cams]
e = regressor.in_plane_error(crops)                 # least squares over the cameras

train_pose("data/LED-pose", card="LED")             # a pose dataset: the 6-output regressor
pose = load_pose("LED-pose", registry="zoo")        # LED-pose@deployed: view -> (c0tc, θu)
"""

from __future__ import annotations

import importlib
import os
from typing import TYPE_CHECKING, Any

# The public names and the module each lives in.  They load on first use
# (PEP 562), so ``vszoo --help`` and registry look-ups that need no network
# do not pay for importing torch.
_EXPORTS: dict[str, str] = {
    "ARCHITECTURES": "models.architectures",
    "Architecture": "models.architectures",
    "DeployModule": "models.architectures",
    "RegressorNet": "models.architectures",
    "architecture_names": "models.architectures",
    "build_model": "models.architectures",
    "count_parameters": "models.architectures",
    "get_architecture": "models.architectures",
    "load_torchvision_checkpoint": "models.architectures",
    "model_config": "models.architectures",
    "model_from_config": "models.architectures",
    "AugmentConfig": "models.augment",
    "Augmenter": "models.augment",
    "ArchitectureError": "models.errors",
    "CheckpointError": "models.errors",
    "ExportError": "models.errors",
    "GateError": "models.errors",
    "InputError": "models.errors",
    "IntegrityError": "models.errors",
    "ModelRefError": "models.errors",
    "ModelsError": "models.errors",
    "RegistryError": "models.errors",
    "TaskError": "models.errors",
    "TrainingError": "models.errors",
    "OnnxModel": "models.export",
    "load_torchscript": "models.export",
    "onnx_bytes": "models.export",
    "to_torchscript": "models.export",
    "torchscript_bytes": "models.export",
    "Preprocessing": "models.preprocess",
    "DEPLOYED": "models.registry",
    "ENV_VAR": "models.registry",
    "GateDecision": "models.registry",
    "ModelRef": "models.registry",
    "Promotion": "models.registry",
    "Registry": "models.registry",
    "VersionRow": "models.registry",
    "default_root": "models.registry",
    "PoseRegressor": "models.pose",
    "PoseTrainResult": "models.pose",
    "evaluate_pose": "models.pose",
    "pose_loss": "models.pose",
    "train_pose": "models.pose",
    "Regressor": "models.regressor",
    "TrainConfig": "models.training",
    "TrainResult": "models.training",
    "train": "models.training",
}

if TYPE_CHECKING:
    from models.architectures import (
        ARCHITECTURES,
        Architecture,
        DeployModule,
        RegressorNet,
        architecture_names,
        build_model,
        count_parameters,
        get_architecture,
        load_torchvision_checkpoint,
        model_config,
        model_from_config,
    )
    from models.augment import AugmentConfig, Augmenter
    from models.errors import (
        ArchitectureError,
        CheckpointError,
        ExportError,
        GateError,
        InputError,
        IntegrityError,
        ModelRefError,
        ModelsError,
        RegistryError,
        TaskError,
        TrainingError,
    )
    from models.export import (
        OnnxModel,
        load_torchscript,
        onnx_bytes,
        to_torchscript,
        torchscript_bytes,
    )
    from models.pose import PoseRegressor, PoseTrainResult, evaluate_pose, pose_loss, train_pose
    from models.preprocess import Preprocessing
    from models.registry import (
        DEPLOYED,
        ENV_VAR,
        GateDecision,
        ModelRef,
        Promotion,
        Registry,
        VersionRow,
        default_root,
    )
    from models.regressor import Regressor
    from models.training import TrainConfig, TrainResult, train


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'models' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def load_regressor(
    ref: str, registry: str | os.PathLike[str] | None = None, form: str = "deployed"
) -> Regressor:
    """The sha256-checked deployable regressor ``ref`` names (``LED`` = ``LED@deployed``).

    ``form="deployed"`` runs the form the version deploys (ONNX; TorchScript for
    versions published before ONNX deployment); see :meth:`Registry.load`.
    """
    from models.registry import Registry

    return Registry(registry).load(ref, form=form)


def load_pose(
    ref: str, registry: str | os.PathLike[str] | None = None, form: str = "deployed"
) -> PoseRegressor:
    """The sha256-checked pose model ``ref`` names (``LED-pose`` = ``LED-pose@deployed``);
    an in-plane regressor is refused (:class:`TaskError`)."""
    from models.registry import Registry

    return Registry(registry).load_pose(ref, form=form)


def regressor_from_training(result: TrainResult) -> Regressor:
    """A :class:`Regressor` of a model straight from :func:`train` (not published)."""
    from models.regressor import Regressor, geometry_record

    info = result.info
    meta = {
        "component": result.component,
        "arch": result.config.arch,
        "metrics": result.metrics,
        "geometry": geometry_record(info.U, info.f, info.z, info.l, info.h),
    }
    return Regressor(result.deploy_module(), result.preprocessing, meta)


__all__ = [
    "ARCHITECTURES",
    "DEPLOYED",
    "ENV_VAR",
    "Architecture",
    "ArchitectureError",
    "AugmentConfig",
    "Augmenter",
    "CheckpointError",
    "DeployModule",
    "ExportError",
    "GateDecision",
    "GateError",
    "InputError",
    "IntegrityError",
    "ModelRef",
    "ModelRefError",
    "ModelsError",
    "OnnxModel",
    "PoseRegressor",
    "PoseTrainResult",
    "Preprocessing",
    "Promotion",
    "Registry",
    "RegistryError",
    "Regressor",
    "RegressorNet",
    "TaskError",
    "TrainConfig",
    "TrainResult",
    "TrainingError",
    "VersionRow",
    "architecture_names",
    "build_model",
    "count_parameters",
    "default_root",
    "evaluate_pose",
    "get_architecture",
    "load_pose",
    "load_regressor",
    "load_torchscript",
    "load_torchvision_checkpoint",
    "model_config",
    "model_from_config",
    "onnx_bytes",
    "pose_loss",
    "regressor_from_training",
    "to_torchscript",
    "torchscript_bytes",
    "train",
    "train_pose",
]
