"""The model card of a registry version: Markdown with a metadata header.

The header sits between ``---`` lines, one ``key: value`` per line with the
value in JSON, so it reads like YAML front matter and parses without a YAML
library (:func:`parse_header`).
"""

from __future__ import annotations

import json
from typing import Any

from models.errors import RegistryError

HEADER_KEYS = (
    "component",
    "version",
    "architecture",
    "parameters",
    "created",
    "dataset_fingerprint",
    "dataset_source",
    "card_fingerprint",
    "val_rmse_mm",
    "test_rmse_mm",
    "val_zero_rmse_mm",
    "test_zero_rmse_mm",
    "leaky_val_rmse_mm",
    "gate_split",
    "gate_threshold_mm",
    "passes_gate",
    "deploy_form",
    "resolution",
    "n_cameras",
)


_FORM_TEXT = {
    "onnx": "ONNX (`model.onnx`), run by ONNX Runtime with one intra-op thread",
    "torchscript": "frozen TorchScript (`model.torchscript.pt`)",
}


def _mm(value: Any) -> str:
    return f"{value:.4f} mm" if isinstance(value, int | float) else "n/a"


def _num(value: Any, spec: str = ".5f") -> str:
    return format(value, spec) if isinstance(value, int | float) else "n/a"


def _figures(m: dict[str, Any], d: dict[str, Any]) -> list[str]:
    """The val and test figures side by side, as a Markdown table."""
    rows = [
        ("insertions", str(len(d["val"])), str(len(d.get("test") or []))),
        ("samples", str(m.get("val_samples", "n/a")), str(m.get("test_samples", "n/a"))),
        ("in-plane error RMSE", _mm(m.get("val_rmse_mm")), _mm(m.get("test_rmse_mm"))),
        ("95th percentile", _mm(m.get("val_p95_mm")), _mm(m.get("test_p95_mm"))),
        (
            "predict-zero baseline (no servoing)",
            _mm(m.get("val_zero_rmse_mm")),
            _mm(m.get("test_zero_rmse_mm")),
        ),
        (
            "largest mean error of one insertion",
            _mm(m.get("val_max_insertion_bias_mm")),
            _mm(m.get("test_max_insertion_bias_mm")),
        ),
        ("RMSE of y", _num(m.get("val_rmse_y")), _num(m.get("test_rmse_y"))),
    ]
    if m.get("val_true_rmse_mm") is not None or m.get("test_true_rmse_mm") is not None:
        rows.append(
            (
                "against the simulator's truth",
                _mm(m.get("val_true_rmse_mm")),
                _mm(m.get("test_true_rmse_mm")),
            )
        )
    lines = [
        "| | val (chose the epoch) | test (decides the gate) |",
        "| --- | --- | --- |",
    ]
    lines += [f"| {name} | {val} | {test} |" for name, val, test in rows]
    return lines


def _provenance(meta: dict[str, Any]) -> list[str]:
    """A paragraph naming the version this one was copied from, if it was (``vszoo copy``)."""
    origin = meta.get("copied_from")
    if not origin:
        return []
    return [
        f"Copied from {origin['ref']} of the registry {origin['registry']} (manifest sha256"
        f" {origin['manifest_sha256']}), created there {origin.get('created')}.",
        "",
    ]


def render_model_card(meta: dict[str, Any]) -> str:
    """The Markdown model card of a version's metadata record."""
    m = meta["metrics"]
    d = meta["dataset"]
    t = meta["training"]
    pre = meta["preprocessing"]
    header = {
        "component": meta["component"],
        "version": meta["version"],
        "architecture": meta["arch"],
        "parameters": m.get("parameters"),
        "created": meta["created"],
        "dataset_fingerprint": d["fingerprint"],
        "dataset_source": d["source"],
        "card_fingerprint": meta["card"]["fingerprint"],
        "val_rmse_mm": m.get("val_rmse_mm"),
        "test_rmse_mm": m.get("test_rmse_mm"),
        "val_zero_rmse_mm": m.get("val_zero_rmse_mm"),
        "test_zero_rmse_mm": m.get("test_zero_rmse_mm"),
        "leaky_val_rmse_mm": m.get("leaky_val_rmse_mm"),
        "gate_split": m.get("gate_split"),
        "gate_threshold_mm": m.get("gate_threshold_mm"),
        "passes_gate": m.get("passes_gate"),
        "deploy_form": meta.get("deploy_form", "torchscript"),
        "resolution": pre["resolution"],
        "n_cameras": pre["n_cameras"],
    }
    lines = ["---", *(f"{k}: {json.dumps(header[k])}" for k in HEADER_KEYS), "---", ""]
    leaky = m.get("leaky_val_rmse_mm")
    lines += [
        f"# {meta['component']}/{meta['version']} — in-plane error regressor ({meta['arch']})",
        "",
        *_provenance(meta),
        "## Intended use",
        "",
        f"Visual servoing of the {meta['component']} insertion (Haugaard et al., Algorithm 1): "
        f"given the crops of all {pre['n_cameras']} cameras around the nominal hole position "
        f"(uint8 RGB, {pre['resolution']} x {pre['resolution']} px spanning "
        f"{pre['crop_side'] * 1e3:.2f} mm, u along +x), predict each camera's label y; the servo "
        "reconstructs the in-plane correction by least squares over the cameras and moves by it, "
        "then a spiral search of the search tolerance finishes the insertion.",
        "",
        f"Deployment form: {_FORM_TEXT.get(header['deploy_form'], header['deploy_form'])}; "
        "normalisation is inside the graph, so it runs without the zoo's code.",
        "",
        "## Data",
        "",
        f"- dataset fingerprint (manifest sha256): `{d['fingerprint']}` (source: {d['source']})",
        f"- split ({d['split_source']}): {len(d['train'])} train insertions, "
        f"{len(d['val'])} val, {len(d.get('test') or [])} test insertions",
        f"- samples: {m.get('train_samples')} train, {m.get('val_samples')} val"
        + (f", {m.get('test_samples')} test" if m.get("test_samples") else ""),
        "",
        "## Metrics (insertions never seen in training)",
        "",
        "The val insertions chose the best epoch, so their figure is biased low; the test",
        "insertions were used neither in training nor in that choice, and were measured once,",
        "after training: their figure is the deploy figure.",
        "",
        *_figures(m, d),
        "",
        f"- deploy gate: the test in-plane RMSE must lie below {_mm(m.get('gate_threshold_mm'))} "
        f"({meta['card']['gate_fraction']} x clearance {meta['card']['clearance_m'] * 1e3:.3f} mm);"
        f" it is **{_mm(m.get('test_rmse_mm'))}** — "
        f"{'passes' if m.get('passes_gate') else 'does not pass'}"
        + (f" ({m['gate_note']})" if m.get("gate_note") else ""),
    ]
    if leaky is not None:
        lines.append(
            f"- contrast, random (leaky) split of the samples: {_mm(leaky)} — optimistic, since "
            "every insertion lies on both sides"
        )
    lines += [
        "",
        "## Training",
        "",
        f"- architecture `{meta['arch']}`, {m.get('parameters')} parameters, "
        f"{t['optimizer']} lr {t['learning_rate']:g}, batch {t['batch_size']}, "
        f"best epoch {m.get('best_epoch')} of {m.get('epochs')} ({m.get('stop_reason')}), "
        f"{m.get('train_seconds', 0):.0f} s",
        f"- augmentation: translate {t['augment']['translate'] * 1e3:.2f} mm, "
        f"mirror {t['augment']['mirror']}, colour gain {t['augment']['colour_gain']}",
        _perturb_line(t.get("perturb")),
        f"- seed {t['seed']}; pretrained: {t.get('pretrained') or 'none (from scratch)'}",
        "",
        "## Limits",
        "",
        "- Valid only for this component, this camera placement and crop geometry: other crops, "
        "cameras or resolutions give meaningless y.",
        "- The labels come from where spiral search succeeded (centred in the insertable region "
        "by probing, where the card asks for it), so the error is measured against those "
        "positions — not against the true hole; raw success positions are off by up to "
        "clearance/2.",
        "- Trained on the variation the dataset covers (lighting, grasp, board, bent pins); a "
        "change of supplier, background, lighting or calibration needs new data: monitor the "
        "deployed error.",
        "- The test figure rests on few insertions; it estimates, not guarantees, the error "
        "on new insertions.",
        "",
    ]
    return "\n".join(lines)


def _perturb_line(perturb: dict[str, Any] | None) -> str:
    """The training perturbations (vsdata.perturb) as the model card states them."""
    if not perturb:
        return "- perturbations: none"
    return (
        f"- perturbations: `{perturb['spec']}`, each on a training crop with probability"
        f" {perturb['share']:g}; photographs: {perturb['photos']}"
    )


def parse_header(text: str) -> dict[str, Any]:
    """The metadata header of a model card."""
    lines = text.splitlines()
    if not lines or lines[0] != "---" or "---" not in lines[1:]:
        raise RegistryError("model card has no metadata header")
    end = lines.index("---", 1)
    out: dict[str, Any] = {}
    for line in lines[1:end]:
        key, sep, value = line.partition(": ")
        if not sep:
            raise RegistryError(f"model card header line {line!r} is not 'key: value'")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            raise RegistryError(f"model card header {key!r}: value is not JSON") from None
    return out


POSE_HEADER_KEYS = (
    "task",
    "component",
    "version",
    "architecture",
    "parameters",
    "created",
    "dataset_fingerprint",
    "dataset_source",
    "card_fingerprint",
    "gate_draw",
    "test_lateral_rmse_mm",
    "test_depth_rmse_mm",
    "test_rz_rmse_deg",
    "test_rotation_rmse_deg",
    "gate_translation_mm",
    "gate_rotation_deg",
    "gate_dof",
    "passes_gate",
    "passes_gate_4dof",
    "passes_gate_6dof",
    "beta_mm_per_deg",
    "deploy_form",
    "resolution",
)

_POSE_ROWS = (
    ("lateral (tx, ty) RMSE", "lateral_rmse_mm", "mm"),
    ("depth (tz) RMSE", "depth_rmse_mm", "mm"),
    ("translation RMSE", "translation_rmse_mm", "mm"),
    ("rz RMSE", "rz_rmse_deg", "deg"),
    ("tilt (rx, ry) RMSE", "tilt_rmse_deg", "deg"),
    ("rotation (angle of R_hat^T R) RMSE", "rotation_rmse_deg", "deg"),
)


def _pose_table(figures: dict[str, Any], draw: str) -> list[str]:
    """The val and test figures of one draw, with the predict-r0 spread beside them."""
    val = figures.get("val", {}).get(draw, {})
    test = figures.get("test", {}).get(draw, {})
    lines = [
        f"| {draw} draw | val (chose the epoch) | test | predict r0 (test) |",
        "| --- | --- | --- | --- |",
        f"| views | {int(val.get('views', 0))} | {int(test.get('views', 0))} | |",
    ]
    for name, key, unit in _POSE_ROWS:
        zero = key.replace("_rmse_", "_zero_rmse_")
        lines.append(
            f"| {name} | {_num(val.get(key), '.4f')} {unit} | {_num(test.get(key), '.4f')} {unit}"
            f" | {_num(test.get(zero), '.4f')} {unit} |"
        )
    return lines


def render_pose_model_card(meta: dict[str, Any]) -> str:
    """The Markdown model card of a pose model's metadata record (:mod:`models.pose`)."""
    m = meta["metrics"]
    d = meta["dataset"]
    t = meta["training"]
    pre = meta["preprocessing"]
    header = {
        "task": "pose",
        "component": meta["component"],
        "version": meta["version"],
        "architecture": meta["arch"],
        "parameters": m.get("parameters"),
        "created": meta["created"],
        "dataset_fingerprint": d["fingerprint"],
        "dataset_source": d["source"],
        "card_fingerprint": meta["card"]["fingerprint"],
        **{k: m.get(k) for k in POSE_HEADER_KEYS[9:21]},
        "deploy_form": meta.get("deploy_form", "onnx"),
        "resolution": pre["resolution"],
    }
    rot = "rotation" if m.get("gate_dof") == 6 else "rz"
    rot_key = f"test_{rot}_rmse_deg"
    figures = m.get("figures", {})
    draws = [str(x["name"]) for x in d.get("draws", [])] if isinstance(d.get("draws"), list) else []
    lines = ["---", *(f"{k}: {json.dumps(header[k])}" for k in POSE_HEADER_KEYS), "---", ""]
    lines += [
        f"# {meta['component']}/{meta['version']} — pose regressor ({meta['arch']})",
        "",
        *_provenance(meta),
        "## Intended use",
        "",
        f"The coarse 6-DOF stage of the {meta['card']['name']} insertion (Bateux et al.): given "
        f"the eye-in-hand camera's view (uint8 RGB, {pre['resolution']} x {pre['resolution']} px,"
        " the dataset's intrinsics K_view), predict (c0tc, thetau) — the pose of the camera in "
        "the reference camera c0 at r0, metres and radians — for a pose-based visual servo "
        "(plant.cell.controllers.pbvs) that hands over to the in-plane stage.",
        "",
        f"Deployment form: {_FORM_TEXT.get(header['deploy_form'], header['deploy_form'])}, input "
        "`images` [B, r, r, 3], output `pose` [B, 6]; normalisation inside the graph.",
        "",
        "## Data",
        "",
        f"- dataset fingerprint (manifest sha256): `{d['fingerprint']}` (source: {d['source']})",
        f"- views: {m.get('train_samples')} train, {m.get('val_samples')} val, "
        f"{m.get('test_samples')} test ({d['split_source']})",
        "",
        "## Metrics (views never seen in training)",
        "",
        *_pose_table(figures, str(m.get("gate_draw", "all"))),
        "",
        f"- pose gate (the {m.get('gate_draw')} draw's test views, {m.get('gate_views')} of them):"
        f" lateral RMSE below {_num(m.get('gate_translation_mm'), '.4f')} mm and {rot} RMSE below"
        f" {_num(m.get('gate_rotation_deg'), '.4f')} deg; it is"
        f" **{_num(m.get('test_lateral_rmse_mm'), '.4f')} mm /"
        f" {_num(m.get(rot_key), '.4f')} deg**"
        f" — {'passes' if m.get('passes_gate') else 'does not pass'}"
        + (f" ({m['gate_note']})" if m.get("gate_note") else ""),
        f"- 4-DOF (x, y, z, rz): {'passes' if m.get('passes_gate_4dof') else 'does not pass'};"
        f" 6-DOF: {'passes' if m.get('passes_gate_6dof') else 'does not pass'}"
        " (depth reported, not gated)",
    ]
    for draw in draws:
        if draw != m.get("gate_draw"):
            lines += ["", *_pose_table(figures, draw)]
    lines += [
        "",
        "## Training",
        "",
        f"- loss: {t.get('loss')}, beta {t.get('beta_mm_per_deg')} mm/deg (the paper's"
        f" {t.get('beta_paper_m_per_deg')} m/deg)",
        f"- architecture `{meta['arch']}`, {m.get('parameters')} parameters, "
        f"{t['optimizer']} lr {t['learning_rate']:g}, batch {t['batch_size']}, "
        f"best epoch {m.get('best_epoch')} of {m.get('epochs')} ({m.get('stop_reason')}), "
        f"{m.get('train_seconds', 0):.0f} s",
        f"- augmentation: colour gain {t['augment']['colour_gain']} (no shift or mirror: "
        "either changes the pose)",
        _perturb_line(t.get("perturb")),
        f"- seed {t['seed']}; pretrained: {t.get('pretrained') or 'none (from scratch)'}",
        "",
        "## Limits",
        "",
        "- Trained on views synthesised from one image by the board plane's homography: parts "
        "standing off the board, other boards, lenses or reference heights are outside it.",
        "- Valid within the draws' spread around r0; the servo must abort beyond it.",
        "- Not an in-plane regressor: the registry refuses to load it as one.",
        "",
    ]
    return "\n".join(lines)
