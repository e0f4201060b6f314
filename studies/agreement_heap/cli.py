"""The heap agreement study's command line, `python -m studies.agreement_heap status|run|analyse`: the runs are
study.py's, the table analyse.py's; only this module imports both."""

from __future__ import annotations

from studies.agreement_heap import study
from studies.run_lock import study_parser


def main(argv=None) -> int:
    ap, _, _ = study_parser(study.__doc__, series_help="only these series (default: study.default_series)",
                            workers_help="runs at once (processes, each on one core; default 1)",
                            analyse_help="the agreement table, results.json / results.md")
    args = ap.parse_args(argv)
    doc, runs = study.load_study()
    if args.command == "analyse":
        from studies.agreement_heap.analyse import analyse

        return analyse(doc, runs)
    return {"status": study.cmd_status, "run": study.cmd_run}[args.command](doc, runs, args)

