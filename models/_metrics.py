"""Evaluation of a regressor on samples: RMSE of ``y`` and of the reconstructed in-plane error.

The deploy figure is the RMSE, in millimetres, of the in-plane error that the
servo would apply — reconstructed from the predicted ``y`` of all cameras by
least squares (:func:`vsdata.labels.error_from_labels`) — against the true
in-plane error of each sample (from its TCP offset).  The predict-zero
baseline (no servoing) is the RMS of the true error itself.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from models._data import SampleSet
from vsdata import DatasetInfo, error_from_labels, error_from_offsets, project_to_plane

EVAL_BATCH = 512


def predict_images(net: torch.nn.Module, crops: NDArray[np.uint8]) -> NDArray[np.float32]:
    """``y [S, cams]`` of crops ``uint8 [S, cams, r, r, 3]`` (eval mode, no gradients);
    ``[S, cams, k]`` for a net of ``k`` outputs."""
    s, cams = crops.shape[:2]
    flat = torch.from_numpy(np.ascontiguousarray(crops)).reshape(s * cams, *crops.shape[2:])
    was_training = net.training
    net.eval()
    out = []
    device = next(net.parameters()).device  # a model training on a GPU is evaluated there
    with torch.inference_mode():
        for begin in range(0, s * cams, EVAL_BATCH):
            chunk = flat[begin : begin + EVAL_BATCH].permute(0, 3, 1, 2).float().div_(255.0)
            out.append(net(chunk.to(device)).cpu())
    net.train(was_training)
    outputs = int(getattr(net, "outputs", 1))
    y = torch.cat(out) if out else torch.zeros((0,) if outputs == 1 else (0, outputs))
    result: NDArray[np.float32] = y.reshape(s, cams, *y.shape[1:]).numpy().astype(np.float32)
    return result


def in_plane_errors(y: NDArray[np.floating[Any]], info: DatasetInfo) -> NDArray[np.float64]:
    """In-plane errors ``e [S, 3]`` (metres) reconstructed from labels ``y [S, cams]``."""
    return error_from_labels(y, info.U, info.f, info.z, info.resolution)


def evaluate(
    y_pred: NDArray[np.float32], samples: SampleSet, info: DatasetInfo
) -> dict[str, float]:
    """RMSE of ``y``, RMSE (mm) of the reconstructed in-plane error, and the zero baseline."""
    if len(samples) == 0:
        return {}
    e_true = error_from_offsets(samples.offsets, info.l)
    e_pred = in_plane_errors(y_pred, info)
    residual = np.linalg.norm(e_pred - e_true, axis=1)
    per_insertion = [
        float(np.linalg.norm((e_pred - e_true)[samples.insertion_of == k].mean(axis=0)) * 1e3)
        for k in np.unique(samples.insertion_of)
    ]
    out = {
        "mse_y": float(np.mean((y_pred - samples.labels) ** 2)),
        "rmse_y": float(np.sqrt(np.mean((y_pred - samples.labels) ** 2))),
        "rmse_mm": float(np.sqrt(np.mean(residual**2)) * 1e3),
        "p95_mm": float(np.percentile(residual, 95) * 1e3),
        "zero_rmse_mm": float(np.sqrt(np.mean(np.sum(e_true**2, axis=1))) * 1e3),
        "max_insertion_bias_mm": max(per_insertion),
        "samples": float(len(samples)),
    }
    if np.all(np.isfinite(samples.truth_shift)):
        # Against the simulator's truly centred position instead of the search's
        # success position: the model's own accuracy, free of the label noise that
        # the search tolerance leaves (evaluation only, sim data only).
        e_truth = project_to_plane(samples.truth_shift, info.l) + e_true
        out["true_rmse_mm"] = float(np.sqrt(np.mean(np.sum((e_pred - e_truth) ** 2, axis=1))) * 1e3)
        label_bias = project_to_plane(samples.truth_shift, info.l)
        out["label_noise_rms_mm"] = float(np.sqrt(np.mean(np.sum(label_bias**2, axis=1))) * 1e3)
    return out
