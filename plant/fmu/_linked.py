"""The MuJoCo an FMU links: the ``libmujoco.so.X.Y.Z`` it carries in ``binaries/``.

An FMU runs the MuJoCo it was exported with, whatever MuJoCo the process around it has;
its trajectories and renders equal the Python plant's only where both are the same
release.  :func:`mujoco_mismatch` is the one line that says when they are not.
"""

from __future__ import annotations

import re
import zipfile
from pathlib import Path

from plant.errors import FmuError

_LIBRARY = re.compile(r"^binaries/[^/]+/libmujoco\.so\.(\d+(?:\.\d+)*)$")


class MujocoVersionWarning(UserWarning):
    """An FMU co-simulated beside a Python plant of another MuJoCo release."""


def linked_mujoco(fmu: str | Path) -> str:
    """The MuJoCo version an FMU (its archive, or the folder it was unpacked to) links."""
    path = Path(fmu)
    try:
        if path.is_dir():
            names = [p.relative_to(path).as_posix() for p in path.glob("binaries/*/*")]
        else:
            with zipfile.ZipFile(path) as z:
                names = z.namelist()
    except (OSError, zipfile.BadZipFile) as exc:
        raise FmuError(f"{path} is not a readable FMU: {exc}") from None
    versions = sorted({m.group(1) for m in map(_LIBRARY.match, names) if m})
    if len(versions) != 1:
        raise FmuError(
            f"{path.name} carries {len(versions) or 'no'} MuJoCo libraries in binaries/"
            + (f" ({', '.join(versions)})" if versions else "")
        )
    return versions[0]


def mujoco_mismatch(fmu_version: str, here: str) -> str | None:
    """One line when the FMU's MuJoCo (``fmu_version``) is not this process's (``here``)."""
    if fmu_version == here:
        return None
    return (
        f"the FMU runs MuJoCo {fmu_version}, this Python has mujoco {here}: its "
        "trajectories and images may differ from the Python plant's"
    )
