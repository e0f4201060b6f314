"""What the discharge-rate agreement studies share (studies.agreement, LIGGGHTS 3.8; studies.agreement_yade,
YADE 2023.02a): a run's summary and mass record, its rate over its series' window by the one fit both
studies use (`bench.liggghts.run_reference.rate_over_window`, dem.analysis underneath), the per-run
execution under the run lock, the command line (`status`, `run`, `analyse`), and the mean ± standard error over seeds
with the table's formatting.

A study's run is any object with `name`, `series` and `folder` (the run folder, runs/<name>), whose
folder holds summary.json (status "ok" or "failed", wall_s) and mass_time.csv (dem.output's format).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Callable

import numpy as np

from bench.liggghts import run_reference
from studies.run_lock import print_status, run_in_pool, run_whole, runs_to_run


def read_summary(run) -> dict | None:
    f = run.folder / "summary.json"
    return json.loads(f.read_text()) if f.exists() else None


def read_mass_time(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(time since opening s, mass above the outlet plane kg) of a mass_time.csv (dem.output's format)."""
    data = np.genfromtxt(path, delimiter=",", names=True)
    return np.atleast_1d(data["time_s"]), np.atleast_1d(data["mass_in_silo_kg"])


def run_rate(doc: dict, run):
    """The run's rate fit (dem.analysis.RateFit) over its series' window, from its mass_time.csv."""
    t, m = read_mass_time(run.folder / "mass_time.csv")
    return run_reference.rate_over_window(t, m, doc["series"][run.series]["window_s"])


def execute(doc: dict, run, make: Callable[[Path], dict]) -> tuple[str, str]:
    """Make the run whole with ``make(tmp)`` (`run_whole`) and say how it went, in one line."""
    summary = run_whole(run.folder, lambda: read_summary(run) is not None, make)
    if isinstance(summary, str):
        return run.name, summary
    if summary["status"] != "ok":
        return run.name, f"failed: {summary['reason']}"
    fit = run_rate(doc, run)
    return run.name, f"rate {fit.rate_kg_s:.4f} +- {fit.stderr_kg_s:.4f} kg/s, {summary['wall_s']:.0f} s"


def cmd_status(doc: dict, runs: list) -> int:
    """Per series: done / all, the failed runs, each done run's rate and wall time."""
    def describe(r, s) -> str:
        fit = run_rate(doc, r)
        return f"{fit.rate_kg_s:.4f} +- {fit.stderr_kg_s:.4f} kg/s  ({s['wall_s']:.0f} s)"

    return print_status(doc, runs, read_summary, describe)


def cmd_run(doc: dict, runs: list, args, task: Callable, order: Callable) -> int:
    """The runs of the wanted series (args.series, else the study's default_series) not done yet, sorted by
    ``order(run)``, through ``task(run)`` in args.workers processes; 1 if any run raised."""
    wanted = args.series or doc["study"]["default_series"]
    todo = runs_to_run(runs, read_summary, args.retry_failed, lambda r: r.series in wanted)
    todo.sort(key=order)
    print(f"{len(todo)} run(s) to do with {args.workers} worker(s), each 1 process / 1 thread", flush=True)
    if not todo:
        return 0
    return 1 if run_in_pool(todo, args.workers, task) else 0


def cli_main(study, analyse_module: str, argv=None) -> int:
    """A rate agreement study's command line, `python -m studies.NAME status|run|analyse`: `study` is its
    study.py (load_study, cmd_status, cmd_run, its docstring the help), `analyse_module` the module whose
    analyse(doc, runs) makes the table, imported only for `analyse` (it may bring matplotlib)."""
    import importlib

    from studies.run_lock import study_parser

    ap, _, _ = study_parser(study.__doc__, series_help="only these series (default: study.default_series)",
                            workers_help="runs at once (processes, each on one core; default 1)",
                            analyse_help="the agreement table, results.json / results.md (and a figure, if any)")
    args = ap.parse_args(argv)
    doc, runs = study.load_study()
    if args.command == "analyse":
        return importlib.import_module(analyse_module).analyse(doc, runs)
    return {"status": study.cmd_status, "run": study.cmd_run}[args.command](doc, runs, args)


def mean_se(values: list[float]) -> tuple[float, float | None]:
    """The mean and its standard error sd / sqrt(n) (None with one value)."""
    v = np.asarray(values, dtype=float)
    return float(v.mean()), float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else None


def fmt_se(x: float | None, scale: float = 1.0, digits: int = 4) -> str:
    return "n/a" if x is None else f"{x * scale:.{digits}f}"


def verdict(x: bool | None, bad: bool) -> str:
    """yes / no, in bold where it is the outcome that needs explaining (`bad`); n/a when undecided."""
    if x is None:
        return "n/a"
    text = "yes" if x else "no"
    return f"**{text}**" if x == bad else text


def not_done_lines(not_done: list[dict]) -> list[str]:
    """The results.md lines for the runs not done ({"run", "series", "status"} each): per series, how many
    are pending and which failed."""
    if not not_done:
        return []
    lines = ["", "Not done (the list in results.json):"]
    for series in dict.fromkeys(x["series"] for x in not_done):
        left = [x for x in not_done if x["series"] == series]
        failed = [x["run"] for x in left if x["status"] != "pending"]
        lines.append(f"- {series}: {len(left) - len(failed)} pending" + (f", failed: {', '.join(failed)}" if failed else ""))
    return lines
