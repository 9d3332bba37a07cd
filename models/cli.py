"""The ``vszoo`` command line: train, list, show, promote, verify, export and evaluate regressors.

Exit codes: 0 ok, 1 a problem found (``verify`` found damage; ``train
--deploy`` trained a model that fails the gate), 2 bad usage or input (one line
``vszoo: error: ...``, never a traceback).  ``--json`` writes JSON on stdout
only; progress goes to stderr.  The registry is ``--registry DIR``, else
``$PEGVS_REGISTRY``, else ``~/.local/share/pegvs/registry``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from typing import Any

from models.errors import ModelsError
from vsdata.cli_base import Parser, add_subcommands, print_json, run_command
from vsdata.errors import VsdataError


def _registry_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--registry",
        metavar="DIR",
        default=None,
        help="registry directory (default: $PEGVS_REGISTRY, else ~/.local/share/pegvs/registry)",
    )


def _arch_option(text: str) -> tuple[str, Any]:
    """``NAME=VALUE`` with VALUE read as JSON (a bare word stays a string)."""
    name, sep, raw = text.partition("=")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return name.strip(), value


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def _positive_float(text: str) -> float:
    return _float_from(text, 0.0, "a positive number", strict=True)


def _nonnegative_float(text: str) -> float:
    return _float_from(text, 0.0, "a number >= 0", strict=False)


def _float_from(text: str, bound: float, what: str, *, strict: bool) -> float:
    """A float above ``bound`` (``strict``) or from it on."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if not (value > bound if strict else value >= bound):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``vszoo``."""
    parser = Parser(prog="vszoo", description="The model zoo of pegvs: in-plane error regressors.")
    sub = add_subcommands(parser)

    t = sub.add_parser("train", help="train a component's regressor and publish it")
    t.add_argument("--data", required=True, metavar="DIR", help="dataset directory (vsdata format)")
    t.add_argument(
        "--card", default=None, help="card name or file (default: the dataset's component)"
    )
    t.add_argument(
        "--arch", default=None, help="architecture (default: the card's; see vszoo archs)"
    )
    t.add_argument(
        "--arch-option",
        action="append",
        default=[],
        type=_arch_option,
        metavar="NAME=VALUE",
        help="an option of the architecture, VALUE in JSON (repeatable), e.g. keypoints=32,"
        " grid=2, widths=[32,48,64] (see vszoo archs; default: the card's)",
    )
    _registry_arg(t)
    t.add_argument("--epochs", type=_positive_int, default=None, help="max epochs (default: card)")
    t.add_argument("--lr", type=_positive_float, default=None, help="learning rate (default: card)")
    t.add_argument(
        "--batch-size", type=_positive_int, default=None, help="batch size (default: card)"
    )
    t.add_argument("--patience", type=_positive_int, default=None, help="early-stopping patience")
    t.add_argument(
        "--warmup-epochs",
        type=_nonnegative_float,
        default=None,
        metavar="E",
        help="ramp the learning rate linearly from 0 over E epochs, 0: none (default: none; a"
        " pose dataset: the card's [eye_in_hand] warmup_epochs)",
    )
    t.add_argument("--seed", type=int, default=None, help="random seed (default: card)")
    t.add_argument("--max-seconds", type=_positive_float, default=None, help="wall-clock budget")
    t.add_argument(
        "--pretrained",
        default=None,
        metavar="FILE",
        help="local torchvision-format ImageNet checkpoint for a ResNet backbone",
    )
    t.add_argument("--no-augment", action="store_true", help="turn the card's augmentation off")
    t.add_argument(
        "--perturb",
        action="append",
        metavar="SPEC",
        help="image perturbations on the training crops, e.g. glow,patch:0.1,noise:5: each item"
        " perturbs a crop with probability --perturb-share (repeatable; replaces the card's"
        " [training.perturb]; see vsdata.perturb)",
    )
    t.add_argument(
        "--perturb-share",
        type=float,
        default=None,
        metavar="P",
        help="probability that an item perturbs a training crop (default 0.5)",
    )
    t.add_argument(
        "--photos",
        default=None,
        metavar="SET|DIR",
        help="photographs patch cuts from: train (default), eval or a folder",
    )
    t.add_argument(
        "--no-perturb", action="store_true", help="turn the card's [training.perturb] off"
    )
    t.add_argument(
        "--no-leaky-contrast",
        action="store_true",
        help="skip the contrast run on a random (leaky) split",
    )
    t.add_argument(
        "--refresh",
        action="store_true",
        help="pick up insertions a collector appends while training",
    )
    t.add_argument(
        "--alias", default="candidate", help="alias set on the new version (default: candidate)"
    )
    t.add_argument(
        "--deploy",
        action="store_true",
        help="also promote to 'deployed' if it passes the gate (exit 1 if not)",
    )
    t.add_argument(
        "--device",
        choices=("auto", "cpu", "cuda"),
        default=None,
        help="where to train: auto (CUDA where torch sees a GPU; the card's default), cpu or"
        " cuda; the published model loads on the CPU either way",
    )
    t.add_argument(
        "--ddp",
        type=_positive_int,
        default=None,
        metavar="N",
        help="data-parallel on N processes: launches torchrun --nproc-per-node N with these"
        " arguments (torch.distributed, gloo on the CPU); the card's batch is split between them",
    )
    t.add_argument(
        "--beta",
        type=float,
        default=None,
        metavar="MM_PER_DEG",
        help="pose datasets only: the loss's weight of the rotation error, mm per degree"
        " (default 10, the paper's 0.01 m/deg)",
    )
    t.add_argument(
        "--dof",
        type=int,
        choices=(4, 6),
        default=None,
        help="pose datasets only: gate on the 6-DOF rotation (default) or on rz (4-DOF)",
    )
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.add_argument("--json", action="store_true", help="JSON summary on stdout")

    ls = sub.add_parser("list", help="list every version")
    _registry_arg(ls)
    ls.add_argument("--json", action="store_true", help="JSON on stdout")

    sh = sub.add_parser("show", help="show one version: metadata, metrics, aliases")
    sh.add_argument("ref", help="LED (= LED@deployed), LED@ALIAS, LED@latest or LED/3")
    _registry_arg(sh)
    sh.add_argument("--json", action="store_true", help="JSON on stdout")

    pr = sub.add_parser("promote", help="point an alias at a version ('deployed' applies the gate)")
    pr.add_argument("ref", help="the version: LED/3, LED@candidate, ...")
    pr.add_argument("alias", help="alias to set, e.g. deployed or candidate")
    pr.add_argument("--force", action="store_true", help="deploy despite the gate (recorded)")
    pr.add_argument("--reason", default=None, help="why (recorded with the alias)")
    _registry_arg(pr)
    pr.add_argument("--json", action="store_true", help="JSON on stdout")

    cp = sub.add_parser(
        "copy",
        help="copy a version from another registry (checked by sha256) as the next version here",
        description="Copy the version REF names in the registry --from into --registry as its"
        " component's next version: every file is checked against the source's manifest"
        " first, the weights and deployed form are copied byte for byte, and the metadata"
        " records the source. 'deployed' is set through promote (the gate) only.",
    )
    cp.add_argument("ref", help="the version in the source: LED/3, LED@perturbed, ...")
    cp.add_argument("--from", required=True, dest="source", metavar="DIR", help="source registry")
    cp.add_argument("--alias", default=None, help="alias to point at the copy (default: none)")
    _registry_arg(cp)
    cp.add_argument("--json", action="store_true", help="JSON on stdout")

    ve = sub.add_parser("verify", help="check every stored file's sha256 and the index")
    _registry_arg(ve)
    ve.add_argument("--json", action="store_true", help="JSON on stdout")

    ex = sub.add_parser("export", help="write a version's deployment form")
    ex.add_argument("ref", help="the version: LED, LED@candidate, LED/3")
    ex.add_argument(
        "--format",
        required=True,
        choices=("onnx", "torchscript"),
        dest="fmt",
        help="onnx: the form the registry deploys (ONNX Runtime); torchscript: for users who"
        " need it (torch.jit is deprecated in torch 2.13)",
    )
    ex.add_argument("--out", required=True, metavar="FILE", help="output file")
    _registry_arg(ex)

    ev = sub.add_parser(
        "eval",
        help="a version's error on held-out crops, clean and perturbed",
        description="Evaluate a version (loaded as the registry deploys it) on the dataset's"
        " held-out insertions (its test split if stored, else val), clean and once per item"
        " of the perturbation specs: in-plane RMSE and p95 (mm, least squares over the"
        " cameras) and the share of samples beyond clearance/2.",
    )
    ev.add_argument("ref", help="the version: LED, LED@candidate, LED/3")
    ev.add_argument("--data", required=True, metavar="DIR", help="dataset directory")
    ev.add_argument(
        "--perturb",
        action="append",
        default=[],
        metavar="SPEC",
        help="items to evaluate, comma-separated; + joins perturbations that act together:"
        " glow,patch:0.1,glow+patch:0.1+noise:5 (repeatable)",
    )
    ev.add_argument(
        "--photos",
        default="eval",
        metavar="SET|DIR",
        help="photographs patch cuts from: eval (default; never used in training), train or"
        " a folder",
    )
    ev.add_argument(
        "--split", choices=("test", "val"), default=None, help="default: test, else val"
    )
    ev.add_argument("--seed", type=int, default=0, help="perturbation seed (default 0)")
    _registry_arg(ev)
    ev.add_argument("--json", action="store_true", help="JSON on stdout")

    sw = sub.add_parser(
        "sweep",
        help="train every architecture x seed, publish all, 'candidate' to the best val",
        description="Train every (architecture, seed) variant of a component, publish each to"
        " the registry and point 'candidate' at the lowest validation in-plane RMSE; with --ray"
        " each variant is a Ray task (num_cpus: --cpus, else the card's [training] cpus, else"
        " 1; a GPU where the architecture wants one and the cluster has one).",
    )
    sw.add_argument("--data", required=True, metavar="DIR", help="dataset directory")
    sw.add_argument("--card", default=None, help="card (default: the dataset's component)")
    sw.add_argument("--seeds", default="0", help="seeds: 0-7, 0,3,5 or 0-3,9 (default 0)")
    sw.add_argument("--archs", default=None, help="architectures, e.g. compact,resnet18")
    _registry_arg(sw)
    sw.add_argument("--epochs", type=_positive_int, default=None, help="max epochs (card)")
    sw.add_argument("--max-seconds", type=_positive_float, default=None, help="budget per variant")
    sw.add_argument("--batch-size", type=_positive_int, default=None, help="batch size (card)")
    sw.add_argument("--lr", type=_positive_float, default=None, help="learning rate (card)")
    sw.add_argument("--patience", type=_positive_int, default=None, help="early stopping (card)")
    sw.add_argument("--device", choices=("auto", "cpu", "cuda"), default=None, help="(card)")
    sw.add_argument(
        "--cpus", type=_positive_int, default=None, help="CPUs (threads) per variant (card, else 1)"
    )
    from vsdata.fleet import add_ray_arguments

    add_ray_arguments(sw)
    sw.add_argument("--json", action="store_true", help="JSON on stdout")

    ar = sub.add_parser("archs", help="list the architectures")
    ar.add_argument("--json", action="store_true", help="JSON on stdout")
    for name, command in COMMANDS.items():
        sub.choices[name].set_defaults(func=command)
    return parser


def _mm(value: Any) -> str:
    return f"{value:.4f}" if isinstance(value, int | float) else "-"


def _figures(m: dict[str, Any]) -> str:
    """The val (selection) and test (gate) in-plane RMSE side by side."""
    return f"val {_mm(m.get('val_rmse_mm'))} mm, test {_mm(m.get('test_rmse_mm'))} mm"


def _extras(m: dict[str, Any]) -> str:
    """The figures beside the val error: zero baseline, simulator truth, leaky contrast."""
    parts = [f"predict-zero {_mm(m.get('val_zero_rmse_mm'))} mm"]
    if m.get("val_true_rmse_mm") is not None:
        parts.append(
            f"vs simulator truth {_mm(m['val_true_rmse_mm'])} mm,"
            f" label noise {_mm(m.get('val_label_noise_rms_mm'))} mm"
        )
    if m.get("leaky_val_rmse_mm") is not None:
        parts.append(f"leaky split {_mm(m['leaky_val_rmse_mm'])} mm")
    return ", ".join(parts)


def _cmd_train(args: argparse.Namespace) -> int:
    from models import _distributed

    if args.ddp is not None and args.ddp > 1 and not _distributed.launched():
        raw = list(getattr(args, "raw_argv", None) or [])
        rest = _distributed.strip_ddp(raw[raw.index("train") + 1 :] if "train" in raw else raw)
        return _distributed.launch(args.ddp, rest)
    if _distributed.launched():  # one of the processes torchrun started
        replicas = _distributed.init_from_env(args.device or "auto")
        try:
            return _train_and_publish(args, replicas)
        finally:
            _distributed.shutdown()
    return _train_and_publish(args, None)


def _is_pose_data(path: str) -> bool:
    from pathlib import Path

    from vsdata._pose_store import is_pose_dataset

    return is_pose_dataset(Path(path))


def _train_and_publish(args: argparse.Namespace, replicas: Any) -> int:
    """Train, then (rank 0 of several processes, or the one process) publish and report."""
    from models.augment import AugmentConfig
    from models.registry import DEPLOYED, Registry
    from models.training import train

    if _is_pose_data(args.data):
        return _train_pose(args, replicas)
    if args.beta is not None or args.dof is not None:
        raise ModelsError("--beta and --dof apply to a pose dataset only")

    overrides: dict[str, Any] = {
        "arch": args.arch,
        "arch_options": dict(args.arch_option) or None,
        "max_epochs": args.epochs,
        "learning_rate": args.lr,
        "batch_size": args.batch_size,
        "patience": args.patience,
        "warmup_epochs": args.warmup_epochs,
        "seed": args.seed,
        "max_seconds": args.max_seconds,
        "pretrained": args.pretrained,
        "leaky_contrast": False if args.no_leaky_contrast else None,
        "refresh": True if args.refresh else None,
        "augment": AugmentConfig() if args.no_augment else None,
        "device": args.device,
    }
    overrides["perturb"] = _perturb_setting(args)
    registry = Registry(args.registry)
    Registry.check_alias(args.alias)
    rank0 = replicas is None or replicas.rank == 0
    result = train(args.data, card=args.card, progress=not args.quiet and rank0, **overrides)
    if not rank0:  # the other processes of a data-parallel run publish nothing
        return 0 if result.passes_gate or not (args.deploy or args.alias == DEPLOYED) else 1
    row = registry.publish(result, alias=None if args.alias == DEPLOYED else args.alias)
    deployed = None
    code = 0
    if args.deploy or args.alias == DEPLOYED:
        if result.passes_gate:
            deployed = registry.promote(row.ref, DEPLOYED)
        else:
            code = 1
    m = result.metrics
    if args.json:
        print_json(
            {
                "published": dataclasses.asdict(row),
                "deployed": dataclasses.asdict(deployed) if deployed else None,
                "metrics": m,
            }
        )
    else:
        gate = "passes" if m["passes_gate"] else "fails"
        note = f" ({m['gate_note']})" if m.get("gate_note") else ""
        print(
            f"{row.ref}: in-plane RMSE {_figures(m)} ({_extras(m)}); "
            f"{gate} the gate {_mm(m['gate_threshold_mm'])} mm on test{note};"
            f" aliases: {', '.join(row.aliases) or '-'}" + ("; deployed" if deployed else "")
        )
    if code:
        print(f"vszoo: {row.ref} fails the deploy gate; not deployed", file=sys.stderr)
    return code


def _train_pose(args: argparse.Namespace, replicas: Any) -> int:
    """``vszoo train`` on a pose dataset: :func:`models.pose.train_pose`, published as
    ``COMPONENT-pose``."""
    from models.pose import BETA, train_pose
    from models.registry import DEPLOYED, Registry

    if args.refresh or args.no_augment:
        raise ModelsError("--refresh and --no-augment do not apply to a pose dataset")
    if replicas is not None and replicas.distributed:
        raise ModelsError("--ddp does not apply to a pose dataset yet")
    overrides: dict[str, Any] = {
        "arch": args.arch,
        "arch_options": dict(args.arch_option) or None,
        "max_epochs": args.epochs,
        "learning_rate": args.lr,
        "batch_size": args.batch_size,
        "patience": args.patience,
        "warmup_epochs": args.warmup_epochs,
        "seed": args.seed,
        "max_seconds": args.max_seconds,
        "pretrained": args.pretrained,
        "device": args.device,
        "perturb": _perturb_setting(args),
    }
    registry = Registry(args.registry)
    Registry.check_alias(args.alias)
    registry.check_writable()
    result = train_pose(
        args.data,
        card=args.card,
        beta=BETA if args.beta is None else args.beta,
        dof=6 if args.dof is None else args.dof,
        progress=not args.quiet,
        **overrides,
    )
    row = registry.publish(result, alias=None if args.alias == DEPLOYED else args.alias)
    deployed, code = None, 0
    if args.deploy or args.alias == DEPLOYED:
        if result.passes_gate:
            deployed = registry.promote(row.ref, DEPLOYED)
        else:
            code = 1
    m = result.metrics
    if args.json:
        print_json(
            {
                "published": dataclasses.asdict(row),
                "deployed": dataclasses.asdict(deployed) if deployed else None,
                "metrics": m,
            }
        )
    else:
        print(f"{row.ref}: {_pose_figures(m)}; aliases: {', '.join(row.aliases) or '-'}"
              + ("; deployed" if deployed else ""))  # fmt: skip
    if code:
        print(f"vszoo: {row.ref} fails the pose gate; not deployed", file=sys.stderr)
    return code


def _deg(value: Any) -> str:
    return f"{value:.4f}" if isinstance(value, int | float) else "-"


def _pose_figures(m: dict[str, Any]) -> str:
    """A pose model's gate figures (the fine draw's test views) and its decisions."""
    gate = "passes" if m.get("passes_gate") else "fails"
    return (
        f"test ({m.get('gate_draw')} draw, {m.get('gate_views')} views) lateral"
        f" {_mm(m.get('test_lateral_rmse_mm'))} mm, depth {_mm(m.get('test_depth_rmse_mm'))} mm,"
        f" rz {_deg(m.get('test_rz_rmse_deg'))} deg, rotation"
        f" {_deg(m.get('test_rotation_rmse_deg'))} deg (val lateral"
        f" {_mm(m.get('val_lateral_rmse_mm'))} mm); {gate} the gate"
        f" {_mm(m.get('gate_translation_mm'))} mm / {_deg(m.get('gate_rotation_deg'))} deg"
        f" ({m.get('gate_dof')}-DOF; 4-DOF {'passes' if m.get('passes_gate_4dof') else 'fails'},"
        f" 6-DOF {'passes' if m.get('passes_gate_6dof') else 'fails'})"
    )


def _perturb_setting(args: argparse.Namespace) -> Any:
    """``perturb=`` of training: None (the card's), False (off) or the command line's."""
    from vsdata.perturb import DEFAULT_SHARE, PerturbSettings, load_photos

    if args.no_perturb:
        if args.perturb or args.perturb_share is not None or args.photos is not None:
            raise ModelsError("--no-perturb takes no --perturb, --perturb-share or --photos")
        return False
    if not args.perturb:
        if args.perturb_share is not None or args.photos is not None:
            raise ModelsError("--perturb-share and --photos need --perturb SPEC")
        return None
    share = DEFAULT_SHARE if args.perturb_share is None else args.perturb_share
    settings = PerturbSettings.parse(args.perturb, share, args.photos or "train")
    if settings.uses_photos:
        load_photos(settings.photos)  # a bad folder fails here, before any training
    return settings


def _cmd_eval(args: argparse.Namespace) -> int:
    from models.registry import Registry
    from models.robustness import evaluate_perturbed, render
    from vsdata import Dataset
    from vsdata.perturb import load_photos, parse_perturb

    if _is_pose_data(args.data):
        return _eval_pose(args)
    chains = parse_perturb(args.perturb) if args.perturb else ()
    photos = load_photos(args.photos) if any(c.uses_photos for c in chains) else args.photos
    regressor = Registry(args.registry).load(args.ref)  # a pose model: refused, one line
    dataset = Dataset.open(args.data)
    report = evaluate_perturbed(
        regressor, dataset, chains, photos=photos, seed=args.seed, split=args.split
    )
    if args.json:
        print_json(report)
    else:
        print(render(report))
    return 0


def _eval_pose(args: argparse.Namespace) -> int:
    """``vszoo eval`` of a pose model on a pose dataset's held-out views (clean)."""
    from models.pose import evaluate_pose
    from models.registry import Registry
    from vsdata import PoseDataset

    if args.perturb:
        raise ModelsError("--perturb is not evaluated on a pose dataset yet")
    regressor = Registry(args.registry).load_pose(args.ref)  # an in-plane model: refused
    report = evaluate_pose(regressor, PoseDataset.open(args.data), split=args.split)
    if args.json:
        print_json(report)
    else:
        lines = [f"{report['ref']} on {report['split']} views of {report['dataset']}:"]
        for draw, f in report["draws"].items():
            lines.append(
                f"  {draw:<7} {int(f.get('views', 0)):>5} views: lateral"
                f" {_mm(f.get('lateral_rmse_mm'))} mm, depth {_mm(f.get('depth_rmse_mm'))} mm,"
                f" rz {_deg(f.get('rz_rmse_deg'))} deg, rotation"
                f" {_deg(f.get('rotation_rmse_deg'))} deg"
            )
        print("\n".join(lines))
    return 0


def _cmd_list(args: argparse.Namespace) -> int:
    from models.registry import Registry

    rows = Registry(args.registry).list_versions()
    if args.json:
        print_json([dataclasses.asdict(r) for r in rows])
        return 0
    if not rows:
        print("(no versions)")
        return 0
    print(
        f"{'REF':<14} {'ARCH':<10} {'VAL mm':>8} {'TEST mm':>8} {'GATE mm':>8}  "
        f"{'ALIASES':<20} CREATED"
    )
    for r in rows:
        print(
            f"{r.ref:<14} {r.arch or '-':<10} {_mm(r.val_rmse_mm):>8} {_mm(r.test_rmse_mm):>8} "
            f"{_mm(r.gate_threshold_mm):>8}  {','.join(r.aliases) or '-':<20} {r.created}"
        )
    return 0


def _cmd_show(args: argparse.Namespace) -> int:
    from models.registry import Registry

    meta = Registry(args.registry).metadata(args.ref)
    if args.json:
        print_json(meta)
        return 0
    m = meta["metrics"]
    if meta.get("task") == "pose":
        pre, data = meta["preprocessing"], meta["dataset"]
        aliases = ", ".join(meta["aliases"]) or "no alias"
        print(
            "\n".join(
                [
                    f"{meta['component']}/{meta['version']}  ({aliases})",
                    "  task           pose (the eye-in-hand view -> (c0tc, thetau))",
                    f"  architecture   {meta['arch']} ({m.get('parameters')} parameters)",
                    f"  created        {meta['created']}",
                    f"  input          {pre['resolution']} x {pre['resolution']} px view",
                    f"  figures        {_pose_figures(m)}",
                    f"  form           {meta.get('deploy_form', 'onnx')}",
                    f"  dataset        {data['fingerprint']} ({data['source']})",
                ]
            )
        )
        return 0
    pre = meta["preprocessing"]
    lines = [
        f"{meta['component']}/{meta['version']}  ({', '.join(meta['aliases']) or 'no alias'})",
        f"  architecture   {meta['arch']} ({m.get('parameters')} parameters)",
        f"  created        {meta['created']}",
        f"  input          {pre['n_cameras']} cameras x {pre['resolution']} px"
        f" over {pre['crop_side'] * 1e3:.2f} mm",
        f"  in-plane RMSE  {_figures(m)} ({_extras(m)})",
        f"  gate           test below {_mm(m.get('gate_threshold_mm'))} mm:"
        f" {'passes' if m.get('passes_gate') and m.get('test_rmse_mm') is not None else 'fails'}"
        + (" (no test figure)" if m.get("test_rmse_mm") is None else ""),
        f"  form           {meta.get('deploy_form', 'torchscript')}",
        f"  dataset        {meta['dataset']['fingerprint']} ({meta['dataset']['source']},"
        f" {len(meta['dataset']['train'])} train / {len(meta['dataset']['val'])} val"
        f" / {len(meta['dataset'].get('test') or [])} test insertions)",
    ]
    for alias, rec in sorted(meta.get("alias_records", {}).items()):
        forced = " FORCED past the gate" if rec.get("forced") else ""
        lines.append(f"  alias {alias:<8} set {rec.get('set_at')}{forced}")
    print("\n".join(lines))
    return 0


def _cmd_promote(args: argparse.Namespace) -> int:
    from models.registry import Registry

    registry = Registry(args.registry)
    record = registry.promote(args.ref, args.alias, force=args.force, reason=args.reason)
    if args.json:
        print_json(dataclasses.asdict(record))
    else:
        forced = " (FORCED past the gate; recorded)" if record.forced else ""
        print(f"{record.component}@{args.alias} -> {record.ref}{forced}")
        if record.gate is not None:
            print(f"  gate: {record.gate.describe()}")
    return 0


def _cmd_copy(args: argparse.Namespace) -> int:
    from models.registry import Registry

    row = Registry(args.registry).copy_from(Registry(args.source), args.ref, alias=args.alias)
    if args.json:
        print_json(dataclasses.asdict(row))
    else:
        alias = f" (alias {args.alias})" if args.alias else ""
        print(f"{row.ref}{alias} <- {args.ref} of {args.source}")
    return 0


def _cmd_verify(args: argparse.Namespace) -> int:
    from models.registry import Registry

    problems = Registry(args.registry).verify()
    if args.json:
        print_json({"ok": not problems, "problems": problems})
    else:
        for line in problems:
            print(line)
        if not problems:
            print("ok")
    return 1 if problems else 0


def _cmd_export(args: argparse.Namespace) -> int:
    from models.registry import Registry

    path = Registry(args.registry).export(args.ref, args.fmt, args.out)
    print(path)
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from pathlib import Path

    from models.registry import default_root
    from models.sweep import parse_archs, parse_seeds, render, sweep
    from vsdata import Dataset
    from vsdata.cards import load_card

    info = Dataset.open(args.data).info
    card = args.card or info.component
    resolved = load_card(card)
    if resolved.name != info.component:
        raise ModelsError(f"the dataset is of {info.component!r}, the card is {resolved.name!r}")
    archs = parse_archs(args.archs or resolved.training.arch)
    seeds = parse_seeds(args.seeds)
    registry = Path(args.registry) if args.registry else default_root()
    overrides = {
        k: v
        for k, v in {
            "max_epochs": args.epochs,
            "max_seconds": args.max_seconds,
            "batch_size": args.batch_size,
            "learning_rate": args.lr,
            "patience": args.patience,
            "device": args.device,
        }.items()
        if v is not None
    }
    summary = sweep(
        str(Path(args.data).resolve()),
        str(resolved.path) if os.sep in card or card.endswith(".toml") else card,
        str(registry.resolve()),
        archs,
        seeds,
        overrides,
        ray_address=args.ray,
        cpus=args.cpus,
        log=None if args.json else lambda line: print(line, file=sys.stderr),
    )
    if args.json:
        print_json(summary)
    else:
        print(render(summary))
    return 1 if summary["failed"] else 0


def _cmd_archs(args: argparse.Namespace) -> int:
    from models.architectures import ARCHITECTURES, build_model, count_parameters

    rows = []
    for name in sorted(ARCHITECTURES):
        spec = ARCHITECTURES[name]
        net, _ = build_model(name)
        rows.append(
            {
                "name": name,
                "description": spec.description,
                "parameters": count_parameters(net),
                "pretrained_format": spec.pretrained_format,
            }
        )
    if args.json:
        print_json(rows)
    else:
        for r in rows:
            print(f"{r['name']:<10} {r['parameters']:>10,d}  {r['description']}")
    return 0


COMMANDS = {
    "train": _cmd_train,
    "list": _cmd_list,
    "show": _cmd_show,
    "promote": _cmd_promote,
    "copy": _cmd_copy,
    "verify": _cmd_verify,
    "export": _cmd_export,
    "eval": _cmd_eval,
    "archs": _cmd_archs,
    "sweep": _cmd_sweep,
}


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``vszoo``; returns the exit code."""
    parser = build_parser()
    parser.set_defaults(raw_argv=list(sys.argv[1:] if argv is None else argv))
    return run_command(parser, argv, (ModelsError, VsdataError))


if __name__ == "__main__":
    sys.exit(main())
