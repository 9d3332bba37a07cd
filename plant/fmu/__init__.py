"""The plant as a native C co-simulation FMU (FMI 2.0 and 3.0) and an fmpy master for it.

``export_fmu(card, fmi_version, out)`` writes the FMU; :mod:`plant.fmu.cosim`
runs the pure controllers of :mod:`plant.cell.controllers` against it.
"""

from plant.fmu._build import MODEL_IDENTIFIER, find_toolchain
from plant.fmu.export import export_fmu

__all__ = ["MODEL_IDENTIFIER", "export_fmu", "find_toolchain"]
