"""The paper's experiments, one resumable command each (`effgrasp-study`)."""

from .cells import STUDIES, Cell, StudyOptions, cells_of
from .report import bootstrap_ci, paired_difference_ci, write_reports
from .runner import run_study

__all__ = ["STUDIES", "Cell", "StudyOptions", "bootstrap_ci", "cells_of", "paired_difference_ci", "run_study",
           "write_reports"]
