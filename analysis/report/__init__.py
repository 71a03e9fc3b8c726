"""Campaign reports: one self-contained HTML file per campaign, and the sessions' recording health.

- :func:`build_campaign_report`, :func:`build_reports` (builder.py, page in template.py)
- :func:`session_health` (health.py): drops, reconnects and gaps read back from a session store
"""

from phenorig.analysis.report.builder import REPORT_NAME, ReportError, build_campaign_report, build_reports
from phenorig.analysis.report.health import session_health

__all__ = ["REPORT_NAME", "ReportError", "build_campaign_report", "build_reports", "session_health"]
