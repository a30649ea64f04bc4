"""Reports from parametrized notebooks: the paper's (``impc report``), a user's (``impc study``)."""

from impc_framework.reporting.report import PAPER_REPORT, STUDIES, ReportResult, run_report
from impc_framework.reporting.study import StudyPlan, StudyResult, plan_study, run_study

__all__ = [
    "PAPER_REPORT",
    "STUDIES",
    "ReportResult",
    "StudyPlan",
    "StudyResult",
    "plan_study",
    "run_report",
    "run_study",
]
