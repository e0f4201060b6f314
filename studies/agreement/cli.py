"""The agreement study's command line, `python -m studies.agreement status|run|analyse`: the runs are
study.py's, the table and figure analyse.py's (studies/rate_agreement.py, cli_main)."""

from __future__ import annotations

from studies import rate_agreement
from studies.agreement import study


def main(argv=None) -> int:
    return rate_agreement.cli_main(study, "studies.agreement.analyse", argv)
