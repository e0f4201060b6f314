"""The YADE agreement study's command line, `python -m studies.agreement_yade status|run|analyse`: the runs
are study.py's, the table analyse.py's (studies/rate_agreement.py, cli_main)."""

from __future__ import annotations

from studies import rate_agreement
from studies.agreement_yade import study


def main(argv=None) -> int:
    return rate_agreement.cli_main(study, "studies.agreement_yade.analyse", argv)
