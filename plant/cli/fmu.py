"""``vsplant export-fmu`` and ``vsplant cosim``: the plant as an FMU, and a master that runs it."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

from plant.errors import FmuError
from plant.sim.conditions import DEFAULT_WORLD, add_conditions_argument, parse_world
from vsdata.cards import load_card


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``export-fmu`` and ``cosim`` to ``vsplant``."""
    p = subparsers.add_parser(
        "export-fmu",
        help="export the plant of a card as a native co-simulation FMU (FMI 2.0 or 3.0)",
        description="Export the plant of a card as a C co-simulation FMU over libmujoco "
        "(no Python at run time). FMI 3.0 adds every camera's crop as a UInt8 array and a "
        "Binary output, rendered inside the FMU (EGL, else OSMesa); --no-cameras leaves them "
        "out, for masters that cannot read them.",
    )
    p.add_argument("--card", required=True, help="card name (cards/NAME.toml) or path")
    p.add_argument("--fmi", type=int, choices=(2, 3), default=2, help="FMI version (default 2)")
    p.add_argument("--out", required=True, type=Path, help="the .fmu file to write")
    p.add_argument(
        "--seed", type=int, default=0, help="default of the FMU's seed parameter (default 0)"
    )
    p.add_argument(
        "--seeds", type=int, default=100, help="seeds 0..N-1 in the FMU's seed table (default 100)"
    )
    p.add_argument(
        "--no-cameras",
        action="store_true",
        help="no camera outputs: the FMU declares no image variables and renders nothing (for "
        "masters without FMI 3.0 Binary or array outputs, e.g. OMSimulator)",
    )
    p.add_argument(
        "--eye-in-hand",
        action="store_true",
        help="export the turning eye-in-hand plant (the card's [eye_in_hand]): TCP rotation "
        "inputs tcp.target.rx/ry/rz and outputs tcp.rx/ry/rz, and with FMI 3.0 the eye-in-hand "
        "image camera.eye.image, its lamps and occluder drawn per capture as the Python "
        "EyePlant's in a world with lights or occluders (--conditions defaults to none)",
    )
    add_conditions_argument(p)
    p.set_defaults(conditions=None)  # the default world depends on --eye-in-hand
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.set_defaults(func=run_export)

    c = subparsers.add_parser(
        "cosim",
        help="co-simulate the spiral, servo or continuous controller against a plant FMU (fmpy)",
        description="Step the FMU with fmpy and the pure controllers the Python plant uses; "
        "print the insertion outcome and write it with the trajectory as JSON.",
    )
    c.add_argument("--fmu", required=True, type=Path, help="FMU from vsplant export-fmu")
    c.add_argument(
        "--controller",
        required=True,
        choices=("spiral", "servo", "continuous", "pbvs"),
        help="pbvs: PBVS of a pose model through a turning --eye-in-hand FMU",
    )
    c.add_argument(
        "--model", help="registry reference of the servo's model (default CARD@deployed)"
    )
    c.add_argument("--registry", help="model registry (default: $PEGVS_REGISTRY or its default)")
    c.add_argument("--seed", type=int, default=None, help="variation seed (default: the FMU's)")
    c.add_argument(
        "--offset-mm",
        type=float,
        nargs=2,
        default=(0.0, 0.0),
        metavar=("DX", "DY"),
        help="initial in-plane error of the start position (mm)",
    )
    c.add_argument("--max-time", type=float, default=300.0, help="simulated seconds at most")
    c.add_argument("--pose-model", help="pbvs: the pose model (none: the simulator's truth)")
    c.add_argument("--pose-registry", help="pbvs: its registry (default: $PEGVS_REGISTRY)")
    c.add_argument("--dof", type=int, choices=(4, 6), default=4, help="pbvs: estimator DOF")
    c.add_argument(
        "--refine",
        action="store_true",
        help="pbvs: refine the pose net's estimates by aligning the eye image to I*"
        " (plant.cell.refine)",
    )
    c.add_argument(
        "--start",
        type=float,
        nargs=6,
        default=(3.0, -2.0, 2.0, 0.0, 0.0, 5.0),
        metavar=("X", "Y", "Z", "RX", "RY", "RZ"),
        help="pbvs: the start's c0Tc, mm and θu in degrees (default 3 -2 2 0 0 5)",
    )
    c.add_argument(
        "--out", type=Path, help="JSON file for outcome and trajectory (default FMU.cosim.json)"
    )
    c.add_argument("--json", action="store_true", help="print the outcome as JSON on stdout")
    c.set_defaults(func=run_cosim_command)


def run_export(args: argparse.Namespace) -> int:
    """Build and write the FMU."""
    from plant.fmu import export_fmu, linked_mujoco

    card = load_card(args.card)
    conditions = args.conditions or ("none" if args.eye_in_hand else DEFAULT_WORLD)
    world = parse_world(conditions)  # ConditionsError: exit 2, nothing written
    path = export_fmu(
        card,
        args.fmi,
        args.out,
        seed=args.seed,
        n_seeds=args.seeds,
        cameras=not args.no_cameras,
        world=world,
        eye_in_hand=args.eye_in_hand,
    )
    summary = {
        "fmu": str(path),
        "card": card.name,
        "fmi_version": args.fmi,
        "bytes": path.stat().st_size,
        "seed": args.seed,
        "seeds": args.seeds,
        "cameras": not args.no_cameras and args.fmi == 3,
        "world": world.name,
        "eye_in_hand": bool(args.eye_in_hand),
        "mujoco": linked_mujoco(path),
    }
    if args.json:
        json.dump(summary, sys.stdout)
        print()
    else:
        print(
            f"wrote {path} (FMI {args.fmi}.0, card {card.name}, MuJoCo {summary['mujoco']}, "
            f"{summary['bytes']} bytes)"
        )
    return 0


def run_cosim_command(args: argparse.Namespace) -> int:
    """Run the co-simulation, print the outcome, write outcome and trajectory."""
    from plant.fmu.cosim import run_cosim

    if not args.fmu.is_file():
        raise FmuError(f"no FMU at {args.fmu}")
    if args.controller == "pbvs":
        return _pbvs_cosim(args)
    result = run_cosim(
        args.fmu,
        args.controller,
        model=args.model,
        registry=args.registry,
        seed=args.seed,
        offset=(args.offset_mm[0] * 1e-3, args.offset_mm[1] * 1e-3),
        max_time=args.max_time,
    )
    out = args.out or args.fmu.with_suffix(".cosim.json")
    data = result.as_dict(with_trajectory=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", dir=out.parent if str(out.parent) else ".")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(data, fh)
            fh.write("\n")
        os.replace(tmp, out)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    o = result.outcome
    if args.json:
        summary = result.as_dict(with_trajectory=False)
        summary["written"] = str(out)
        json.dump(summary, sys.stdout)
        print()
    else:
        where = (
            "-"
            if o.success_position is None
            else "(" + ", ".join(f"{v * 1e3:.3f}" for v in o.success_position) + ") mm"
        )
        print(
            f"{args.controller} on {args.fmu.name}: "
            f"{'inserted' if o.success else 'NOT inserted'} after {o.attempts} attempts, "
            f"{o.time.total:.3f} s simulated, at {where}; wrote {out}"
        )
    return 0 if o.success else 1


def _pbvs_cosim(args: argparse.Namespace) -> int:
    """``vsplant cosim --controller pbvs``: PBVS through the turning FMU; exit 0 when it
    converged."""
    import math

    from plant.fmu.cosim import run_pbvs_cosim

    regressor = None
    if args.pose_model:
        from models.registry import Registry

        registry = args.pose_registry or os.environ.get("PEGVS_REGISTRY")
        if not registry:
            raise FmuError("--pose-model needs --pose-registry (or $PEGVS_REGISTRY)")
        regressor = Registry(registry).load_pose(args.pose_model)
    s = args.start
    start = [s[0] * 1e-3, s[1] * 1e-3, s[2] * 1e-3, *(math.radians(v) for v in s[3:])]
    result = run_pbvs_cosim(
        args.fmu,
        regressor,
        start,
        dof=args.dof,
        seed=args.seed,
        max_time=args.max_time,
        estimator=(args.pose_model or "simulator truth") + (" + refinement" if args.refine else ""),
        refine=args.refine,
    )
    out = args.out or args.fmu.with_suffix(".pbvs.json")
    out.write_text(json.dumps(result.as_dict()) + "\n")
    summary = result.outcome.as_dict()
    if args.json:
        json.dump({"estimator": result.estimator, **summary, "written": str(out)}, sys.stdout)
        print()
    else:
        print(
            f"pbvs ({result.estimator}) on {args.fmu.name}: {summary['status']} after"
            f" {summary['iterations']} iterations, {summary['final_translation_mm']:.3f} mm /"
            f" {summary['final_rotation_deg']:.3f} deg from r0 (truth); wrote {out}"
        )
    return 0 if result.outcome.converged else 1
