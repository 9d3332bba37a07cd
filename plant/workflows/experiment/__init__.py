"""The Table I / Fig. 7 experiment in simulation: trials with and without servoing, report."""

from plant.workflows.experiment._records import (
    PAPER_TABLE_I,
    Summary,
    Trial,
    summarise,
    summarise_all,
)
from plant.workflows.experiment._report import plot_fig7, table_markdown, write_report

__all__ = [
    "PAPER_TABLE_I",
    "Summary",
    "Trial",
    "plot_fig7",
    "summarise",
    "summarise_all",
    "table_markdown",
    "write_report",
]
