"""The SBC study's command line, `python -m studies.sbc run|summarise|power|pairs-sweep`: the replications are
sbc.py's, the power table power.py's (which builds on sbc.py), the pairs sweep pairs_sweep.py's (on power.py);
only this module imports them all."""

from __future__ import annotations

from studies.sbc import sbc


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m studies.sbc", description=sbc.__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run the replications not yet done (resumable)")
    r.add_argument("--reps", type=int, default=100)
    r.add_argument("--workers", type=int, default=1)
    s = sub.add_parser("summarise", help="table, verdict and rank histograms from the layout's replications")
    for q in (r, s):
        q.add_argument("--layout", choices=sbc.LAYOUTS, default="silo",
                       help="silo: the earlier experiment (default); column: the shipped one")
    pw = sub.add_parser("power", help="the power table: the SBC on deliberately wrong pipelines (studies/sbc/power.py)")
    pw.add_argument("action", choices=("run", "summarise"))
    sw = sub.add_parser("pairs-sweep", help="the correct pipeline's SBC against the number of paired runs "
                                            "(studies/sbc/pairs_sweep.py)")
    sw.add_argument("action", choices=("run", "summarise"))
    pw.add_argument("--pairs", type=int, default=None, metavar="K",
                    help="run: the twin's pairs at the first K points of pairs_sweep_points.json (default "
                         "power.K_PAIRS); summarise writes a table per K present")
    for q in (pw, sw):
        q.add_argument("--studies", type=int, default=None, help="repeated studies (default: the module's STUDIES)")
        q.add_argument("--reps", type=int, default=None, help="replications per study (default: the module's REPS)")
    a = ap.parse_args(argv)
    if a.command in ("power", "pairs-sweep"):
        from studies.sbc import pairs_sweep, power

        if (a.studies is not None and a.studies < 1) or (a.reps is not None and a.reps < power.MIN_REPS):
            ap.error(f"--studies must be >= 1 and --reps >= {power.MIN_REPS}")
        if a.command == "pairs-sweep":
            return pairs_sweep.main(a.action, a.studies, a.reps)
        if a.pairs is not None:
            if a.action != "run":
                raise SystemExit("studies.sbc power: --pairs is for `power run`; `power summarise` writes a table "
                                 "per pair count present")
            power.pair_points(a.pairs)  # a K the points file cannot give refused here, before any compute
        return power.main(a.action, a.studies, a.reps, a.pairs)
    if a.command == "run":
        if a.reps < 1 or a.workers < 1:
            ap.error("--reps and --workers must be >= 1")
        return sbc.run(a.reps, a.workers, a.layout)
    t = sbc.summarise(a.layout)
    print((sbc.HERE / f"sbc{sbc._suffix(a.layout)}.md").read_text())
    return 0 if t["ok"] else 1
