"""The Table I / Fig. 7 experiment in simulation, and Table II over worlds of conditions:
arms on the same draws, statistics, report."""

from plant.workflows.experiment._arms import (
    CARD,
    DEFAULT_ARMS,
    POSITIONING_STAGES,
    SEARCH_STAGES,
    Arm,
    load_models,
)
from plant.workflows.experiment._records import (
    PAPER_TABLE_I,
    Summary,
    Trial,
    summarise,
    summarise_all,
)
from plant.workflows.experiment._report import (
    plot_fig7,
    report_markdown,
    results_record,
    table_i,
    table_markdown,
    write_report,
)
from plant.workflows.experiment._run import run_component, timing_model
from plant.workflows.experiment._settings import ExperimentSettings
from plant.workflows.experiment._table2 import table_ii

__all__ = [
    "CARD",
    "DEFAULT_ARMS",
    "PAPER_TABLE_I",
    "POSITIONING_STAGES",
    "SEARCH_STAGES",
    "Arm",
    "ExperimentSettings",
    "Summary",
    "Trial",
    "load_models",
    "plot_fig7",
    "report_markdown",
    "results_record",
    "run_component",
    "summarise",
    "summarise_all",
    "table_i",
    "table_ii",
    "table_markdown",
    "timing_model",
    "write_report",
]
