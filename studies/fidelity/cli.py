"""The fidelity study's command line, `python -m studies.fidelity status|run|analyse|pairs|chain-series|chain-check|next-pair`:
the runs are study.py's, the results analyse.py's, the paired-runs CSV export.py's, the whole-chain validation
chain.py's, the next pair's ranking next_pair.py's; only this module imports them all."""

from __future__ import annotations

from studies.fidelity import study
from studies.run_lock import study_parser


def main(argv=None) -> int:
    ap, sub, p = study_parser(study.__doc__, series_help="only these series (default: all)",
                              workers_help="runs at once (processes; default 1)",
                              analyse_help="Beverloo fit, checks, plots and results.json from the done runs")
    p.add_argument("--runs", nargs="*", help="only these runs, by name (e.g. the ridge ends of a point set first)")
    p.add_argument("--threads", type=int, default=1, help="threads per run (default 1)")
    p.add_argument("--resume-across-versions", action="store_true",
                   help="continue checkpoints written at another thread count or DEM version (recorded in the "
                        "run's summary.json, see dem run --resume-across-versions)")
    p = sub.add_parser("pairs", help="write the paired runs as an experiment's [correction] paired_runs CSV")
    p.add_argument("--experiment", required=True, help="the experiment file whose parameters and DEM model they are for")
    p.add_argument("--out", required=True, help="the CSV to write (replaced whole)")
    for name, what in (("chain-series", "write the whole-chain validation's members into study.toml as a series "
                                        "of the paper's procedure (starts no run)"),
                       ("chain-check", "judge the whole chain (design-model GP x correction) by the done runs of "
                                       "that series")):
        p = sub.add_parser(name, help=what)
        p.add_argument("--posterior", required=True, help="the posterior file (bayescal fit) of the calibration")
        if name == "chain-series":
            p.add_argument("--k", type=int, default=3, help="members (at least 3; default 3)")
            p.add_argument("--along", default="mu0", help="the parameter whose quantiles they span (default mu0)")
        else:
            p.add_argument("--out", required=True, help="folder for chain.json and chain.md")
    p = sub.add_parser("next-pair", help="rank the pair points without a fine run by how much of the ratio model's "
                                          "variance over the posterior a pair there removes (starts no run)")
    p.add_argument("--experiment", required=True, help="the experiment whose paired-runs correction it is")
    p.add_argument("--posterior", required=True, help="the posterior file (bayescal fit) of that experiment")
    p.add_argument("--json", help="also write the ranking here")
    args = ap.parse_args(argv)
    doc, runs = study.load_study()
    if args.command == "analyse":
        from studies.fidelity.analyse import analyse

        return analyse(doc, runs)
    if args.command == "pairs":
        from studies.fidelity.export import cmd_pairs

        return cmd_pairs(doc, runs, args)
    if args.command == "next-pair":
        from studies.fidelity.next_pair import cmd_next_pair

        return cmd_next_pair(doc, runs, args)
    if args.command.startswith("chain-"):
        from studies.fidelity import chain

        return {"chain-series": chain.cmd_chain_series, "chain-check": chain.cmd_chain_check}[args.command](
            doc, runs, args)
    return {"status": study.cmd_status, "run": study.cmd_run}[args.command](doc, runs, args)

