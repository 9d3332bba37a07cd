"""The ``pngdir`` source: a folder of PNG crops plus one JSON of offsets and calibration.

For real cells that log images their own way.  The folder holds
``dataset.json`` (name changeable with ``--meta``) and the PNGs it names,
paths relative to the folder.  All lengths in metres, world frame::

    {
      "component": "LED",                      # card name
      "l": [0, 0, -1],                         # insertion direction (unit)
      "h": [0.10, 0.02, 0.0],                  # nominal hole position
      "resolution": 64,                        # r: every PNG is r x r, 8-bit RGB
      "crop_side": 0.008,                      # crop side at the hole
      "cameras": [                             # nominal calibration, OpenCV convention
        {"name": "cam0", "width": 1280, "height": 1024, "fx": 2400.0, "fy": 2400.0,
         "cx": 640.0, "cy": 512.0,
         "rotation": [[...], [...], [...]],    # world-from-camera
         "position": [x, y, z]}                # camera centre
      ],
      "insertions": [
        {"id": "2024-05-01T10-00-00", "success_tcp": [x, y, z], "attempts": 7,
         "source": {"cell": "A"},              # optional free metadata
         "samples": [
           {"offset": [dx, dy, dz],            # TCP minus success TCP
            "crops": ["ins0/000_cam0.png", "ins0/000_cam1.png"]},   # one per camera, in order
           ...]}
      ]
    }

The crops must already be laid out as :mod:`vsdata.crop` does (square, centred
on the projected ``h``, ``u`` along +x); labels are computed from the offsets.
Everything but the pixels is checked before the dataset is created; a bad PNG
later aborts the build (the CLI then removes the output).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from vsdata._info import DatasetInfo
from vsdata._reader import Dataset
from vsdata._writer import DatasetWriter
from vsdata.camera import Camera
from vsdata.cards import load_card
from vsdata.errors import SourceError, VsdataError
from vsdata.progress import Progress
from vsdata.splits import split_by_insertion

META = "dataset.json"


def _vector(where: str, value: Any) -> list[float]:
    if (
        not isinstance(value, list)
        or len(value) != 3
        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
    ):
        raise SourceError(f"{where}: expected 3 numbers (metres), got {value!r}")
    return [float(v) for v in value]


def read_meta(
    path: Path, card_fingerprint: str | None = None
) -> tuple[DatasetInfo, list[dict[str, Any]]]:
    """Parse and check ``dataset.json``: the info and the insertions with resolved PNG paths."""
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SourceError(f"{path}: no such file (the folder needs a {META})") from None
    except (OSError, ValueError) as exc:
        raise SourceError(f"{path}: not readable JSON: {exc}") from None
    if not isinstance(raw, dict):
        raise SourceError(f"{path}: expected a JSON object")
    where = str(path)
    for key in ("component", "l", "h", "resolution", "crop_side", "cameras", "insertions"):
        if key not in raw:
            raise SourceError(f"{where}: missing field {key!r}")
    if not isinstance(raw["cameras"], list) or not raw["cameras"]:
        raise SourceError(f"{where}: cameras: expected a non-empty list")
    try:
        cameras = tuple(Camera.from_dict(c) for c in raw["cameras"])
        info = DatasetInfo(
            component=raw["component"],
            cameras=cameras,
            l=np.asarray(_vector(f"{where}: l", raw["l"])),
            h=np.asarray(_vector(f"{where}: h", raw["h"])),
            resolution=raw["resolution"],
            crop_side=raw["crop_side"],
            source="pngdir",
            card_fingerprint=card_fingerprint,
            extra={"pngdir": str(path.parent.resolve()), "meta": path.name},
        )
    except VsdataError as exc:
        if isinstance(exc, SourceError):
            raise
        raise SourceError(f"{where}: {exc}") from None
    insertions = raw["insertions"]
    if not isinstance(insertions, list) or not insertions:
        raise SourceError(f"{where}: insertions: expected a non-empty list")
    folder = path.parent
    seen: set[str] = set()
    out = []
    for i, ins in enumerate(insertions):
        at = f"{where}: insertions[{i}]"
        if not isinstance(ins, dict):
            raise SourceError(f"{at}: expected an object")
        for key in ("id", "success_tcp", "samples"):
            if key not in ins:
                raise SourceError(f"{at}: missing field {key!r}")
        ident = ins["id"]
        if not isinstance(ident, str) or ident in seen:
            raise SourceError(f"{at}: id {ident!r} is not a string or appears twice")
        seen.add(ident)
        attempts = ins.get("attempts", 0)
        if isinstance(attempts, bool) or not isinstance(attempts, int) or attempts < 0:
            raise SourceError(f"{at}: attempts: expected an integer >= 0, got {attempts!r}")
        source = ins.get("source", {})
        if not isinstance(source, dict):
            raise SourceError(f"{at}: source: expected an object")
        samples = ins["samples"]
        if not isinstance(samples, list) or not samples:
            raise SourceError(f"{at}: samples: expected a non-empty list")
        offsets, files = [], []
        for s, sample in enumerate(samples):
            sat = f"{at}.samples[{s}]"
            if not isinstance(sample, dict) or "offset" not in sample or "crops" not in sample:
                raise SourceError(f"{sat}: expected an object with 'offset' and 'crops'")
            offsets.append(_vector(f"{sat}.offset", sample["offset"]))
            crops = sample["crops"]
            if not isinstance(crops, list) or len(crops) != info.n_cameras:
                raise SourceError(
                    f"{sat}.crops: expected {info.n_cameras} PNG paths (one per camera),"
                    f" got {crops!r}"
                )
            row = []
            for name in crops:
                png = folder / str(name)
                if not isinstance(name, str) or not png.is_file():
                    raise SourceError(f"{sat}.crops: no such file {png}")
                row.append(png)
            files.append(row)
        out.append(
            {
                "id": ident,
                "success_tcp": _vector(f"{at}.success_tcp", ins["success_tcp"]),
                "attempts": attempts,
                "source": {"kind": "pngdir", **source},
                "offsets": np.asarray(offsets, dtype=np.float64),
                "files": files,
            }
        )
    return info, out


def read_png(path: Path, r: int) -> np.ndarray:
    """An ``r x r`` 8-bit RGB PNG as ``uint8 [r, r, 3]`` (RGB order)."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise SourceError(f"{path}: not a readable image")
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        channels = 1 if image.ndim == 2 else image.shape[2]
        raise SourceError(
            f"{path}: expected 8-bit RGB, got {image.dtype} with {channels} channel(s)"
        )
    if image.shape[:2] != (r, r):
        raise SourceError(f"{path}: {image.shape[1]}x{image.shape[0]} pixels, expected {r}x{r}")
    return np.ascontiguousarray(image[:, :, ::-1])


def build_pngdir(
    folder: Path,
    out: Path,
    *,
    meta: str = META,
    card: str | None = None,
    val: float | None = None,
    seed: int = 0,
    progress: bool = False,
) -> dict[str, Any]:
    """Build the dataset at ``out`` from ``folder``; returns a summary."""
    if not folder.is_dir():
        raise SourceError(f"{folder}: no such folder")
    fingerprint = None
    if card is not None:
        loaded = load_card(card)
        fingerprint = loaded.fingerprint()
    info, insertions = read_meta(folder / meta, fingerprint)
    if card is not None and loaded.name != info.component:
        raise SourceError(
            f"{folder / meta}: component {info.component!r} but --card is {loaded.name!r}"
        )
    r = info.resolution
    total = sum(len(ins["files"]) for ins in insertions)
    with (
        DatasetWriter.create(out, info) as writer,
        Progress(total, "pngdir", enabled=progress, unit="samples") as bar,
    ):
        for ins in insertions:
            crops = np.empty((len(ins["files"]), info.n_cameras, r, r, 3), dtype=np.uint8)
            for s, row in enumerate(ins["files"]):
                for c, png in enumerate(row):
                    crops[s, c] = read_png(png, r)
                bar.update(1)
            writer.add_insertion(
                ins["id"],
                crops=crops,
                offsets=ins["offsets"],
                success_tcp=np.asarray(ins["success_tcp"]),
                attempts=ins["attempts"],
                source=ins["source"],
            )
        ids = writer.insertion_ids
        if val is not None and val > 0:
            writer.set_splits(split_by_insertion(ids, val=val, seed=seed))
        splits = writer.splits
    return {
        "source": "pngdir",
        "input": str(folder),
        "out": str(out),
        "component": info.component,
        "insertions": len(ids),
        "samples": total,
        "splits": {k: len(v) for k, v in splits.items()},
    }


def export_pngdir(dataset: Dataset, folder: Path, meta: str = META) -> Path:
    """Write ``dataset`` as a pngdir folder (the inverse of the source); returns the JSON path."""
    folder.mkdir(parents=True, exist_ok=True)
    info = dataset.info
    insertions = []
    for ident in dataset.insertion_ids:
        ins = dataset.insertion(ident)
        (folder / ident).mkdir(exist_ok=True)
        samples = []
        for s in range(ins.num_samples):
            names = []
            for c, cam in enumerate(info.cameras):
                name = f"{ident}/{s:04d}_{cam.name}.png"
                if not cv2.imwrite(
                    str(folder / name), np.ascontiguousarray(ins.crops[s, c, :, :, ::-1])
                ):
                    raise SourceError(f"{folder / name}: cannot write")
                names.append(name)
            samples.append({"offset": ins.offsets[s].tolist(), "crops": names})
        insertions.append(
            {
                "id": ident,
                "success_tcp": ins.success_tcp.tolist(),
                "attempts": ins.attempts,
                "source": {k: v for k, v in ins.source.items() if k != "kind"},
                "samples": samples,
            }
        )
    data = {
        "component": info.component,
        "l": info.l.tolist(),
        "h": info.h.tolist(),
        "resolution": info.resolution,
        "crop_side": info.crop_side,
        "cameras": [c.to_dict() for c in info.cameras],
        "insertions": insertions,
    }
    path = folder / meta
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path


class PngDirSource:
    """``vsdata build --source pngdir --input DIR --out OUT``: PNG crops + a JSON of offsets."""

    name = "pngdir"
    help = "a folder of PNG crops plus dataset.json with offsets and calibration (real cells)"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        """``--input`` (required), ``--meta``, ``--card``, ``--val``, ``--seed``."""
        parser.add_argument(
            "--input", required=True, type=Path, metavar="DIR", help="the PNG folder"
        )
        parser.add_argument("--meta", default=META, help=f"JSON file inside DIR (default {META})")
        parser.add_argument("--card", default=None, help="component card: records its fingerprint")
        parser.add_argument("--val", type=float, default=None, help="also split: val fraction")
        parser.add_argument("--seed", type=int, default=0, help="split seed (default 0)")

    def build(self, args: argparse.Namespace, out: Path, progress: bool) -> dict[str, Any]:
        """Build from ``args.input`` into ``out``."""
        return build_pngdir(
            Path(args.input),
            out,
            meta=args.meta,
            card=args.card,
            val=args.val,
            seed=args.seed,
            progress=progress,
        )
