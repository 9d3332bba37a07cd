"""Small real datasets for the vsdata tests, written with the real DatasetWriter."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from vsdata import DatasetInfo, DatasetWriter, look_at

REPO = Path(__file__).resolve().parents[2]


def make_info(
    cams: int = 2, r: int = 16, side: float = 0.008, h: tuple = (0.1, 0.02, 0.0)
) -> DatasetInfo:
    """Cameras at 35 deg elevation, 200 mm from the hole, 90 deg apart in azimuth; board flat."""
    hv = np.asarray(h, dtype=np.float64)
    cameras = []
    for j in range(cams):
        az, el = math.radians(-45.0 - 90.0 * j), math.radians(35.0)
        pos = hv + 0.2 * np.array(
            [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
        )
        cameras.append(look_at(f"cam{j}", pos, hv, 320, 240, math.radians(5.0)))
    return DatasetInfo(
        component="LED",
        cameras=tuple(cameras),
        l=np.array([0.0, 0.0, -1.0]),
        h=hv,
        resolution=r,
        crop_side=side,
        source="test",
        extra={"purpose": "vsdata tests"},
    )


def insertion_arrays(info: DatasetInfo, n: int, seed: int) -> dict[str, np.ndarray]:
    """Crops (a distinct pattern per seed) and offsets (paper's sampling: 1 mm disc, 1 mm depth)."""
    rng = np.random.default_rng(seed)
    r, cams = info.resolution, info.n_cameras
    radius, angle = rng.uniform(0, 1e-3, n), rng.uniform(0, 2 * math.pi, n)
    offsets = np.stack([radius * np.cos(angle), radius * np.sin(angle), rng.uniform(0, 1e-3, n)], 1)
    crops = rng.integers(0, 256, (n, cams, r, r, 3), dtype=np.uint8)
    return {"crops": crops, "offsets": offsets}


def write_dataset(root: Path, insertions: int = 4, samples: int = 10, **info_kw: object) -> Path:
    """A dataset of ``insertions`` x ``samples`` with an extra ``true_hole`` per insertion."""
    info = make_info(**info_kw)  # type: ignore[arg-type]
    with DatasetWriter.create(root, info) as writer:
        for k in range(insertions):
            arrays = insertion_arrays(info, samples, seed=k)
            writer.add_insertion(
                f"ins{k:03d}",
                crops=arrays["crops"],
                offsets=arrays["offsets"],
                success_tcp=info.h + np.array([0.0, 0.0, 0.002]),
                attempts=k + 1,
                source={"seed": k},
                extras={"true_hole": info.h + 1e-4 * k},
            )
    return root


def tree(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` with its bytes (to show that nothing changed)."""
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def run_cli(
    *args: str | os.PathLike[str], timeout: float = 120
) -> subprocess.CompletedProcess[str]:
    """``vsdata ARGS`` in a subprocess (the real entry point), text output captured."""
    return subprocess.run(
        [sys.executable, "-m", "vsdata.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=REPO,
    )


def assert_clean_error(proc: subprocess.CompletedProcess[str], *needles: str) -> None:
    """Exit 2, one ``vsdata...: error:`` line on stderr containing ``needles``, no traceback.

    Progress-bar lines drawn before the error are allowed; the error line is the last one.
    """
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if "error:" in ln]
    assert len(errors) == 1 and lines[-1] == errors[0], proc.stderr
    assert errors[0].startswith("vsdata"), errors[0]
    for needle in needles:
        assert needle in errors[0], (needle, errors[0])
