"""The ``vsdata`` command line: build, inspect, verify, split and montage datasets.

Exit codes: 0 ok, 1 a problem found (``verify``) or a build that stopped before it was
complete (its committed insertions kept, one line with the command that resumes it), 2 bad
usage or input (one line ``vsdata: error: ...``, never a traceback, nothing half-written,
nothing of an existing dataset changed), 130 interrupted (what was committed kept).
``--json`` writes JSON on stdout only; progress goes to stderr.
"""

from __future__ import annotations

import argparse
import shlex
import shutil
import sys
from pathlib import Path
from typing import Any

from vsdata._info import FORMAT_NAME, FORMAT_VERSION
from vsdata.cli_base import EXIT_INTERRUPTED, Parser, add_subcommands, print_json, run_command
from vsdata.errors import DatasetError, IncompleteBuildError, VsdataError
from vsdata.sources import Source, describe_sources, load_source


def _find_source(argv: list[str]) -> str | None:
    """The value of ``--source`` in ``vsdata build`` arguments, before full parsing."""
    for k, arg in enumerate(argv):
        if arg == "--source" and k + 1 < len(argv):
            return argv[k + 1]
        if arg.startswith("--source="):
            return arg.split("=", 1)[1]
    return None


def _sources_epilog() -> str:
    lines = ["sources (registered through the entry-point group pegvs.sources):"]
    for name, text in describe_sources():
        lines.append(f"  {name:<8} {text}")
    lines.append("`vsdata build --source NAME --help` lists a source's own options.")
    return "\n".join(lines)


EXIT_INCOMPLETE = 1
"""``vsdata build`` stopped before it was complete; what it committed is kept."""


def build_parser(
    source: Source | None = None, list_sources: bool = False, argv: list[str] | None = None
) -> argparse.ArgumentParser:
    """The parser of ``vsdata``; ``source`` adds that source's options to ``build``.

    ``argv`` (the command's arguments, default ``sys.argv[1:]``) is what a build that stops
    early prints back, with ``--append``, as the command that resumes it.
    """
    parser = Parser(
        prog="vsdata",
        description="Datasets of self-supervised visual-servoing samples (pegvs).",
    )
    parser.add_argument("--version", action="version", version=f"{FORMAT_NAME} {FORMAT_VERSION}")
    sub = add_subcommands(parser)

    build = sub.add_parser(
        "build",
        help="build a dataset from a source (pngdir, sim, bag, ...)",
        description="Build a dataset at --out from a registered source.\n\n"
        "exit codes: 0 built; 2 bad input: one line, nothing half-written, an existing\n"
        "dataset unchanged; 1 stopped before it was complete (workers that kept dying, too\n"
        "many failed insertions) and 130 interrupted: the committed insertions are kept\n"
        "and one line says how many and the --append command that resumes the build.",
        epilog=_sources_epilog() if list_sources else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    build.add_argument("--source", required=True, metavar="NAME", help="the source (see below)")
    build.add_argument(
        "--out",
        required=True,
        type=Path,
        metavar="DIR",
        help="dataset directory: new or empty (a source's --append continues one there)",
    )
    build.add_argument("--quiet", action="store_true", help="no progress bar")
    build.add_argument("--json", action="store_true", help="print the build summary as JSON")
    if source is not None:
        source.add_arguments(build)
    build.set_defaults(
        func=_cmd_build,
        source_obj=source,
        build_argv=list(sys.argv[1:] if argv is None else argv),
    )

    inspect = sub.add_parser(
        "inspect", help="summarise a dataset", description="Summarise a dataset."
    )
    inspect.add_argument("dir", type=Path, metavar="DIR")
    inspect.add_argument("--json", action="store_true", help="JSON on stdout")
    inspect.set_defaults(func=_cmd_inspect)

    verify = sub.add_parser(
        "verify",
        help="check schema, shapes, splits and every sha256",
        description="Check a dataset: exit 0 when clean, 1 with one line per problem.",
    )
    verify.add_argument("dir", type=Path, metavar="DIR")
    verify.add_argument("--json", action="store_true", help="JSON on stdout")
    verify.add_argument("--quiet", action="store_true", help="no progress bar")
    verify.set_defaults(func=_cmd_verify)

    split = sub.add_parser(
        "split",
        help="split by insertion (stored in the dataset)",
        description="Split by insertion, by ratio (seeded, deterministic) or by explicit ids.",
    )
    split.add_argument("dir", type=Path, metavar="DIR")
    split.add_argument("--val", type=float, help="validation fraction, e.g. 0.2")
    split.add_argument("--test", type=float, default=0.0, help="test fraction (default 0)")
    split.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    split.add_argument("--val-ids", metavar="ID,ID", help="explicit validation insertions")
    split.add_argument("--test-ids", metavar="ID,ID", help="explicit test insertions")
    split.add_argument("--json", action="store_true", help="JSON on stdout")
    split.set_defaults(func=_cmd_split)

    montage = sub.add_parser(
        "montage",
        help="draw crops with l, u and q.u as arrows (Fig. 4)",
        description="Draw a grid of crops (rows: samples, columns: cameras) with the insertion"
        " direction l (red), the error direction u (black) and q.u (white) into a PNG.",
    )
    montage.add_argument("dir", type=Path, metavar="DIR")
    montage.add_argument("--out", required=True, type=Path, metavar="PNG", help="output .png")
    montage.add_argument("--insertion", action="append", metavar="ID", help="only these (repeat)")
    montage.add_argument("--samples", type=int, default=6, help="rows (default 6)")
    montage.add_argument("--seed", type=int, default=0, help="sample choice seed (default 0)")
    montage.add_argument("--tile", type=int, default=224, help="tile size in px (default 224)")
    montage.add_argument(
        "--perturb",
        action="append",
        metavar="SPEC",
        help="draw the crops clean and under each item of SPEC instead (the paper's Fig. 3),"
        " e.g. glow,patch:0.1,glow+patch:0.1+noise:5 (repeatable; see vsdata.perturb)",
    )
    montage.add_argument(
        "--photos",
        default="train",
        metavar="SET|DIR",
        help="photographs patch cuts from: train (default), eval or a folder of your own",
    )
    montage.add_argument("--json", action="store_true", help="JSON on stdout")
    montage.set_defaults(func=_cmd_montage)
    return parser


def _open(path: Path) -> Any:
    from vsdata._pose_store import PoseDataset, is_pose_dataset
    from vsdata._reader import Dataset

    return PoseDataset.open(path) if is_pose_dataset(path) else Dataset.open(path)


# --- commands -------------------------------------------------------------------
def _cmd_build(args: argparse.Namespace) -> int:
    source: Source = args.source_obj
    out: Path = args.out
    appending = bool(getattr(args, "append", False))  # a source that can continue a dataset
    existed = out.exists()
    had_content = existed and (not out.is_dir() or any(out.iterdir()))
    if had_content and not appending:
        hint = " (--append continues it)" if hasattr(args, "append") else ""
        raise VsdataError(
            f"{out}: exists and is not an empty directory; refusing to overwrite{hint}"
        )
    try:
        summary = source.build(args, out, not args.quiet)
    except IncompleteBuildError as exc:
        # Not bad input: what the build committed stays, and the dataset is valid.
        print(f"vsdata build: error: {exc}; {_kept(out, args, exc.resumable)}", file=sys.stderr)
        return EXIT_INCOMPLETE
    except KeyboardInterrupt:
        print(f"vsdata build: interrupted; {_kept(out, args, True)}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except VsdataError:
        # Bad input: remove what this build created, so nothing half-written remains; a
        # directory that had content before (a dataset being appended to) is left as it was.
        if out.exists() and not had_content:
            if existed:
                for child in out.iterdir():
                    shutil.rmtree(child) if child.is_dir() else child.unlink()
            else:
                shutil.rmtree(out, ignore_errors=True)
        raise
    if args.json:
        print_json(summary)
    else:
        ins, smp = summary.get("insertions", "?"), summary.get("samples", "?")
        print(f"built {out} from source {source.name}: {ins} insertions, {smp} samples")
    return 0


def _kept(out: Path, args: argparse.Namespace, resumable: bool) -> str:
    """What a build that stopped early left at ``out``, and how to continue it (one line)."""
    try:
        dataset = _open(out)
    except DatasetError:
        return f"nothing was written to {out}"
    text = (
        f"kept the {len(dataset)} insertions committed to {out}"
        f" ({dataset.num_samples()} samples; `vsdata verify {shlex.quote(str(out))}` checks them)"
    )
    if not hasattr(args, "append"):
        return text
    if not resumable:
        return f"{text}; --append would draw the same insertions (each from its seed) again"
    argv = list(args.build_argv)
    if "--append" not in argv:
        argv.append("--append")
    return f"{text}; resume with: {shlex.join(['vsdata', *argv])}"


def _cmd_inspect(args: argparse.Namespace) -> int:
    from vsdata._summary import render, summarise

    summary = summarise(_open(args.dir))
    if args.json:
        print_json(summary)
    else:
        print(render(summary))
    return 0


def _cmd_verify(args: argparse.Namespace) -> int:
    from vsdata._verify import verify_dataset

    problems = verify_dataset(args.dir, progress=not args.quiet)
    if args.json:
        report: dict[str, Any] = {"path": str(args.dir), "ok": not problems, "problems": problems}
        if not problems:
            dataset = _open(args.dir)
            report.update(
                insertions=len(dataset),
                samples=dataset.num_samples(),
                fingerprint=dataset.fingerprint(),
            )
        print_json(report)
    else:
        for line in problems:
            print(line)
        if not problems:
            dataset = _open(args.dir)
            print(
                f"ok: {args.dir}: {len(dataset)} insertions, {dataset.num_samples()} samples,"
                f" every file matches its sha256"
            )
        else:
            print(f"vsdata verify: {len(problems)} problem(s) in {args.dir}", file=sys.stderr)
    return 1 if problems else 0


def _ids(text: str | None) -> list[str]:
    return [t for t in (text or "").split(",") if t.strip()] if text else []


def _cmd_split(args: argparse.Namespace) -> int:
    from vsdata._writer import DatasetWriter
    from vsdata.splits import split_by_ids, split_by_insertion

    explicit = args.val_ids is not None or args.test_ids is not None
    if explicit and args.val is not None:
        raise VsdataError("split: give either --val/--test fractions or --val-ids/--test-ids")
    if not explicit and args.val is None:
        raise VsdataError("split: --val (a fraction) or --val-ids is required")
    dataset = _open(args.dir)
    ids = dataset.insertion_ids
    if explicit:
        splits = split_by_ids(ids, val=_ids(args.val_ids), test=_ids(args.test_ids))
    else:
        splits = split_by_insertion(ids, val=args.val, test=args.test, seed=args.seed)
    with DatasetWriter.open(args.dir) as writer:
        writer.set_splits(splits)
    dataset.refresh()
    per = dataset.samples_per_insertion()
    sizes = {
        k: {"insertions": len(v), "samples": sum(per[i] for i in v)} for k, v in splits.items()
    }
    if args.json:
        print_json({"path": str(args.dir), "splits": splits, "sizes": sizes})
    else:
        text = ", ".join(
            f"{k} {v['insertions']} ({v['samples']} samples)" for k, v in sizes.items()
        )
        print(f"{args.dir}: {text}")
    return 0


def _cmd_montage(args: argparse.Namespace) -> int:
    from vsdata._montage import draw_montage

    if args.out.suffix.lower() != ".png":
        raise VsdataError(f"montage: --out must end in .png, got {args.out}")
    if not args.out.parent.is_dir():
        raise VsdataError(f"montage: {args.out.parent}: no such directory")
    if args.perturb:
        return _montage_perturbed(args)
    result = draw_montage(
        _open(args.dir),
        args.out,
        insertion_ids=args.insertion,
        samples=args.samples,
        seed=args.seed,
        tile=args.tile,
    )
    if args.json:
        print_json(result)
    else:
        rows, cols = len(result["samples"]), len(result["cameras"])
        print(f"wrote {args.out} ({rows} samples x {cols} cameras)")
    return 0


def _montage_perturbed(args: argparse.Namespace) -> int:
    from vsdata._perturb_montage import draw_perturb_montage
    from vsdata.perturb import load_photos, parse_perturb

    chains = parse_perturb(args.perturb)  # a bad spec or folder fails before anything is drawn
    photos = load_photos(args.photos) if any(c.uses_photos for c in chains) else None
    result = draw_perturb_montage(
        _open(args.dir),
        args.out,
        chains,
        photos,
        insertion_ids=args.insertion,
        samples=args.samples,
        seed=args.seed,
        tile=args.tile,
    )
    if args.json:
        print_json(result)
    else:
        rows, cols = len(result["samples"]), len(result["perturbations"]) + 1
        print(f"wrote {args.out} ({rows} samples x clean + {cols - 1} perturbations)")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``vsdata``; returns the exit code."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    source = None
    is_build = bool(args_list) and args_list[0] == "build"
    try:
        if is_build and (name := _find_source(args_list[1:])) is not None:
            source = load_source(name)
    except VsdataError as exc:
        print(f"vsdata build: error: {exc}", file=sys.stderr)
        return 2
    parser = build_parser(source, list_sources=is_build and source is None, argv=args_list)
    return run_command(parser, args_list, (VsdataError,))


if __name__ == "__main__":
    sys.exit(main())
