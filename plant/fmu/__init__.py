"""The plant as a native C co-simulation FMU (FMI 2.0 and 3.0) and an fmpy master for it.

``export_fmu(card, fmi_version, out)`` writes the FMU; :mod:`plant.fmu.cosim`
runs the pure controllers of :mod:`plant.cell.controllers` against it;
``linked_mujoco(fmu)`` is the MuJoCo release an FMU carries and runs.
"""

from plant.fmu._build import MODEL_IDENTIFIER, find_toolchain
from plant.fmu._linked import MujocoVersionWarning, linked_mujoco
from plant.fmu.export import export_fmu

__all__ = [
    "MODEL_IDENTIFIER",
    "MujocoVersionWarning",
    "export_fmu",
    "find_toolchain",
    "linked_mujoco",
]
