"""The ``bag`` source of ``vsdata build``: a dataset from a logged ROS bag.

``vsdata build --source bag --bag BAG [--topics map.toml] --card LED --out DIR``
reads the bag (:func:`plant.bags.reader.read_bag` checks everything but the
pixels first), crops every chosen image around the nominal hole ``h`` with the
nominal calibration from ``CameraInfo`` + ``/tf_static`` exactly as the sim
source crops the rendered images (:func:`vsdata.crop.extract_crop`), takes the
offsets of the paired TCP poses from the success position, and writes the
dataset into a hidden temporary directory that is moved to ``DIR`` only when
complete: a bad bag never leaves a partial dataset.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from plant.bags._topics import load_topic_map
from plant.bags.reader import NS, BagLog, LoggedInsertion, iter_sample_images, read_bag
from plant.errors import PlantError
from vsdata import DatasetInfo, DatasetWriter, extract_crop, load_card, split_by_insertion
from vsdata.cards import Card
from vsdata.errors import SourceError, SplitError
from vsdata.progress import Progress

DEFAULT_L = (0.0, 0.0, -1.0)
"""Insertion direction when neither the bag's session event nor the topic map gives one."""


def dataset_info(log: BagLog, card: Card) -> DatasetInfo:
    """The :class:`DatasetInfo` of a dataset built from ``log`` for ``card``."""
    session = log.session
    component = session.get("component")
    if isinstance(component, str) and component != card.name:
        raise SourceError(
            f"bag {log.path} was recorded for component {component!r}, not for card {card.name!r}"
        )
    if log.hole is None:
        raise SourceError(
            f"bag {log.path} has no nominal hole: no topic {log.topic_map.hole} and no "
            "[cell] hole in the topic map"
        )
    if isinstance(session.get("l"), list):
        l_vec = np.asarray(session["l"], dtype=np.float64)
    elif log.topic_map.l_value is not None:
        l_vec = np.asarray(log.topic_map.l_value, dtype=np.float64)
    else:
        l_vec = np.asarray(DEFAULT_L)
    extra = {
        "bag": str(log.path),
        "storage": log.storage,
        "topic_map": log.topic_map.source,
        "oversample": card.cameras.oversample,
        "session": session,
    }
    return DatasetInfo(
        component=card.name,
        cameras=log.cameras,
        l=l_vec,
        h=log.hole,
        resolution=card.cameras.resolution,
        crop_side=card.cameras.crop_side,
        source="bag",
        card_fingerprint=card.fingerprint(),
        extra=extra,
    )


def _split_seed(log: BagLog, card: Card, seed: int | None) -> int:
    """The split seed: given, else the recording's (as the sim source splits), else the card's."""
    if seed is not None:
        return seed
    recorded = log.session.get("seed")
    if isinstance(recorded, int) and not isinstance(recorded, bool):
        return recorded
    return card.training.seed


def _source_of(log: BagLog, ins: LoggedInsertion) -> dict[str, Any]:
    out: dict[str, Any] = dict(ins.source)
    out.update(
        {
            "kind": "bag",
            "bag": str(log.path),
            "storage": log.storage,
            "time_range": [ins.start / NS, ins.end / NS],
        }
    )
    return out


def build_dataset(
    bag: str | Path,
    out: str | Path,
    card: Card,
    *,
    topics: str | Path | None = None,
    progress: bool = False,
    val_fraction: float | None = None,
    split_seed: int | None = None,
    test_fraction: float | None = None,
) -> dict[str, Any]:
    """Write the dataset of ``bag`` at ``out`` (absent or an empty directory); returns a summary.

    Splits by insertion with the card's ``val_fraction`` and ``test_fraction``
    unless given (too few insertions for both: no split), seeded as
    the recording was (its session event), else with the card's training seed.
    Bag problems raise :class:`~plant.errors.BagError`, dataset ones
    :class:`~vsdata.errors.VsdataError`; either way nothing is left at ``out``.
    """
    target = Path(out)
    if target.exists() and (not target.is_dir() or any(target.iterdir())):
        raise SourceError(f"{target}: exists and is not an empty directory; refusing to overwrite")
    log = read_bag(bag, load_topic_map(topics))
    ready = [i for i in log.successful if i.samples]
    if not ready:
        raise SourceError(
            f"bag {log.path}: no successful insertion with samples "
            f"({len(log.insertions)} insertion(s), {len(log.successful)} successful)"
        )
    info = dataset_info(log, card)
    r, oversample, cams = info.resolution, card.cameras.oversample, info.n_cameras
    geometry = info.geometry
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.building-", dir=target.parent))
    try:
        writer = DatasetWriter.create(tmp / "dataset", info)
        crops = [np.zeros((len(i.samples), cams, r, r, 3), dtype=np.uint8) for i in ready]
        left = [len(i.samples) * cams for i in ready]
        total = sum(left)
        with writer, Progress(total, "bag", enabled=progress, unit="img") as bar:
            for i, s, c, rgb in iter_sample_images(log, tuple(ready)):
                crops[i][s, c] = extract_crop(rgb, geometry[c], r, oversample)
                left[i] -= 1
                bar.update(1)
                if left[i] == 0:
                    ins = ready[i]
                    assert ins.success_tcp is not None
                    offsets = np.stack([smp.tcp for smp in ins.samples]) - ins.success_tcp
                    writer.add_insertion(
                        ins.insertion_id,
                        crops=crops[i],
                        offsets=offsets,
                        success_tcp=ins.success_tcp,
                        attempts=ins.attempts,
                        source=_source_of(log, ins),
                        extras=ins.extras or None,
                    )
                    crops[i] = crops[i][:0]  # free the pixels of a written insertion
            unfinished = [ready[i].insertion_id for i, n in enumerate(left) if n]
            if unfinished:
                raise SourceError(
                    f"bag {log.path}: images of insertion(s) {', '.join(unfinished)} vanished "
                    "between the two reading passes"
                )
            ids = [i.insertion_id for i in ready]
            fraction = card.training.val_fraction if val_fraction is None else val_fraction
            test = card.training.test_fraction if test_fraction is None else test_fraction
            if len(ids) >= 2 and fraction > 0:
                with contextlib.suppress(SplitError):  # too few insertions: no splits
                    writer.set_splits(
                        split_by_insertion(
                            ids, val=fraction, test=test, seed=_split_seed(log, card, split_seed)
                        )
                    )
        os.replace(tmp / "dataset", target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {
        "source": "bag",
        "bag": str(log.path),
        "storage": log.storage,
        "out": str(target),
        "insertions": len(ready),
        "failed_insertions": [i.insertion_id for i in log.insertions if not i.succeeded],
        "samples": sum(len(i.samples) for i in ready),
        "cameras": [c.name for c in info.cameras],
        "images": total,
    }


class BagSource:
    """``vsdata build --source bag``: builds a dataset from a ROS 1 or ROS 2 bag."""

    name = "bag"
    help = "a ROS bag logged by a cell or by `vsplant record` (layout: plant/bags/TOPICS.md)"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        """``--bag`` (required), ``--topics`` (optional topic map); ``--card`` if not there yet."""
        parser.add_argument("--bag", required=True, help="the bag (ROS 2 directory or .bag)")
        parser.add_argument(
            "--topics",
            default=None,
            metavar="MAP.toml",
            help="topic map of a cell whose names differ (see plant/bags/TOPICS.md)",
        )
        if not any("--card" in a.option_strings for a in parser._actions):
            parser.add_argument("--card", required=True, help="component card name or path")

    def build(self, args: argparse.Namespace, out: Path, progress: bool) -> dict[str, Any]:
        """Build the dataset at ``out`` from ``args.bag`` (bag problems: :class:`SourceError`)."""
        try:
            card = args.card if isinstance(args.card, Card) else load_card(args.card)
            return build_dataset(args.bag, out, card, topics=args.topics, progress=progress)
        except PlantError as exc:  # a BagError: vsdata's CLI knows only VsdataError
            raise SourceError(str(exc)) from None
