"""``bayescal`` command line: design / export / fit / plot / analyse / report / plan / gain.

    bayescal design CONFIG [--n N] [--out CAMPAIGN] [--replicates R] [--workers W] [--threads-per-run T]
                           [--scheduler ADDRESS]
    bayescal design CAMPAIGN --status [--json]
    bayescal design CONFIG --refine posterior.nc --n M [--rounds R] [--target-ratio F] [--refine-out DIR]
    bayescal validate posterior.nc --k K [--k-outside M] [--replicates R] --out DIR [--workers W]
                      [--threads-per-run T]
    bayescal export CAMPAIGN --csv FILE | --netcdf FILE
    bayescal fit CAMPAIGN_OR_CONFIG [--out posterior.nc] [--json]
    bayescal export-sets posterior.nc [--out DIR] [--n-members K] [--validation validation.json]
    bayescal plot posterior.nc --out DIR
    bayescal analyse posterior.nc --out DIR [--n-base N] [--seed S]
    bayescal report CAMPAIGN_OR_CONFIG --out report.html [--posterior posterior.nc] [--validation DIR]
                    [--analysis DIR]
    bayescal plan POSTERIOR.nc CANDIDATES.toml [--draws N] [--inner M] [--seed S] [--quantity EXPR]
                  [--json OUT]
    bayescal gain BEFORE.nc AFTER.nc [--json OUT]

Errors a user can cause (a bad argument included) print one line, ``bayescal: error: ...``, and exit with
status 2, before any work starts; an output path is checked for writability before any compute. The exit
statuses are listed in :data:`EXIT_CODES` (and ``bayescal --help``).

Output: what a command was asked for (tables, summaries, the files written; with ``--json`` one JSON
document) goes to stdout; progress, notes and warnings go through :mod:`logging` (logger ``bayescal``) to
stderr: INFO by default, only warnings with ``-q/--quiet`` (which also turns the progress bars off),
DEBUG with ``-v/--verbose`` (e.g. each finished run). The one-line errors are printed whatever the level.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import platform
import socket
import sys
import time
from pathlib import Path
from typing import Callable

from dem import atomic

from bayescal import __version__
from bayescal.errors import BayescalError, SchedulerLostError

EXIT_CODES = f"""exit status:
  0    done (design: every run done; fit: converged, every ensemble 50 autocorrelation times long and,
       across the ensembles, split R-hat < 1.01 and bulk and tail ESS >= 400 for every parameter)
  1    finished short of that: design runs failed (see --status, rerun with --retry-failed) or are left
       pending; fit stopped at --max-steps before 50 autocorrelation times, or failed the R-hat / ESS check
  2    an error, in one line: a bad argument, output path, config or campaign (found before any work),
       or a lost worker process (completed runs are kept; rerun the same command to resume)
  {SchedulerLostError.exit_code}    the Dask scheduler was lost mid-campaign: completed runs are kept; rerun the same
       command to resume
  130  interrupted (completed runs are kept; rerun the same command to resume)"""


LOGGER = logging.getLogger("bayescal")
LEVELS = {-1: logging.WARNING, 0: logging.INFO, 1: logging.DEBUG}  # -q, default, -v


class _StderrHandler(logging.StreamHandler):
    """Plain lines to whatever ``sys.stderr`` is when a line is written (a test may have replaced it)."""

    def __init__(self) -> None:
        super().__init__()
        self.setFormatter(logging.Formatter("%(message)s"))

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value) -> None:  # StreamHandler.__init__ sets it
        pass


_HANDLER = _StderrHandler()


def configure_logging(verbosity: int) -> None:
    """The ``bayescal`` logger to stderr at the level of -q / -v (:data:`LEVELS`)."""
    if _HANDLER not in LOGGER.handlers:
        LOGGER.addHandler(_HANDLER)
    LOGGER.setLevel(LEVELS[verbosity])


class _Parser(argparse.ArgumentParser):
    """An argument error is one line, like every other user error (the usage is one --help away)."""

    def error(self, message: str):
        print(f"bayescal: error: {message} (see `{self.prog} --help`)", file=sys.stderr)
        sys.exit(2)


def _int_at_least(lo: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"must be >= {lo} (got {v})")
        return v

    return parse


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0 (got {v:g})")
    return v


def unwritable_reason(path: Path, folder: bool) -> str | None:
    """Why a command could not write its output ``path`` (a file, or a folder it creates and fills), or
    None. Checked before any compute, so a long fit is not lost to a bad --out at the end. Files go
    beside a file output too (fit's surrogate, report's figures), so its folder must be writable."""
    if path.exists() and path.is_dir() != folder:
        return f"{path} is {'a file, not a folder' if folder else 'a folder, not a file'}"
    if path.exists() and not os.access(path, os.W_OK):
        return f"{path} is not writable"
    where = path if folder else path.parent
    while not where.exists():  # the folders still to be made: the nearest existing one must take them
        where = where.parent
    if not where.is_dir():
        return f"{where} is a file, not a folder"
    from dem.output import write_probe

    try:  # a probe file, not os.access: permission bits say yes on read-only mounts, to root, under ACLs
        write_probe(where)
    except OSError as e:
        return f"folder {where} is not writable ({e.strerror})"
    return None


def _output(folder: bool) -> Callable[[str], Path]:
    """An argparse type for an output path: refused at once (one line) when it cannot be written."""
    def parse(text: str) -> Path:
        if not text.strip():
            raise argparse.ArgumentTypeError("an empty name: give a path to write")
        path = Path(text)
        why = unwritable_reason(path, folder)
        if why:
            raise argparse.ArgumentTypeError(f"cannot write {path}: {why}; choose another path")
        return path

    return parse


OUT_FILE, OUT_FOLDER = _output(False), _output(True)

SIMULATOR_HELP = ("simulator for the design runs, overriding the experiment's [simulator] name (default 'dem', the "
                  "project's DEM silo): a name registered in the bayescal.simulators entry-point group ('dem', "
                  "'command', 'liggghts') or 'package.module:callable', e.g. bayescal.testing:beverloo_ridge, a cheap "
                  "model for tests (docs/simulators.md); a campaign keeps the simulator it was made with")


STORED_HELP = ("run the simulator a stored record (the posterior's experiment, the campaign store) names even when "
               "it runs a program or imports code outside bayescal; refused without it, showing what it would run "
               "(docs/trust.md)")


def _is_config(target: str) -> bool:
    return target.lower().endswith(".toml")


def _log(msg: str) -> None:
    """The ``log`` callback the CLI gives the pipeline: INFO, or WARNING for a line that starts with
    "warning:" (the pipeline's convention, e.g. the prior-data check's), so that -q still shows it."""
    LOGGER.log(logging.WARNING if msg.startswith("warning:") else logging.INFO, msg)


def _json_safe(obj):
    """``obj`` with NaN / inf floats as None (strict JSON has no NaN) and numpy scalars as Python ones."""
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if hasattr(obj, "item") and not isinstance(obj, (str, bytes)):  # numpy scalar
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _print_json(doc: dict) -> None:
    print(json.dumps(_json_safe(doc), indent=2, allow_nan=False))


def _progress(a: argparse.Namespace) -> bool:
    return not (a.no_progress or a.verbosity < 0)


def _campaign_for(target: str, need_match: bool = True):
    """(store, experiment) from a campaign path or an experiment TOML (whose [design] store is used),
    opened read-only: for the commands that only read a campaign."""
    from bayescal.experiment.config import load_experiment
    from bayescal.campaign.store import CampaignStore

    if _is_config(target):
        exp = load_experiment(target)
        path = exp.store_path()
        if path is not None and not path.exists():
            raise BayescalError(f"campaign store not found: {path} (the [design] store of {target}); run "
                                f"`bayescal design {target}` first")
        store = CampaignStore.open(path, read_only=True)
        if need_match:
            store.check_experiment(exp)
        return store, exp
    store = CampaignStore.open(target, read_only=True)
    return store, store.experiment()


def _design_exit(store) -> int:
    """0 when every run of the campaign is done; else 1, saying what is left and how to finish it."""
    counts = store.counts()
    if counts["failed"]:
        LOGGER.warning(f"{counts['failed']} run(s) failed (reasons: `bayescal design {store.path} --status`); "
                       f"rerun the same command with --retry-failed to run them again")
    if counts["pending"] or counts["running"]:
        LOGGER.warning(f"{counts['pending'] + counts['running']} run(s) not done: rerun the same command to finish "
                       f"them")
    return 0 if counts["done"] == sum(counts.values()) else 1


def cmd_design(a: argparse.Namespace) -> int:
    from bayescal.experiment.config import load_experiment
    from bayescal.campaign.runner import available_cores, check_before_running, resolve_simulator, run_campaign
    from bayescal.campaign.conventions import simulator_conventions
    from bayescal.campaign.store import CampaignStore, utc_now

    if a.status:
        store, _ = _campaign_for(a.target, need_match=False)
        with store:
            _print_status(store, a.json, last_command=True)
        return 0
    if not _is_config(a.target):
        raise BayescalError(f"design needs an experiment config (.toml), not {a.target!r} (use --status to "
                            f"summarise a campaign)")
    exp = load_experiment(a.target)
    out = a.out or exp.store_path()
    if a.out:
        exp = exp.storing_in(out)  # its checkpoints beside the store it writes, not the [design] store's
    check_before_running(a.workers, a.threads_per_run, a.scheduler)
    if a.refine:
        return _refine(a, exp, out)
    n = a.n if a.n is not None else exp.design.n
    reps = a.replicates if a.replicates is not None else exp.design.replicates
    rpoints = a.replicated_points if a.replicated_points is not None else exp.design.replicated_points
    spec = a.simulator or exp.simulator.name
    sim = resolve_simulator(spec, exp)
    if hasattr(sim, "check"):
        sim.check()
    with CampaignStore.create(out, exp, simulator=spec) as store:
        with store.lock():  # before the design changes: a refused second process changes nothing
            store.record_conventions(simulator_conventions(sim, exp))  # they travel with the numbers (export-sets)
            added = store.ensure_design(exp, n, reps, rpoints)
            if added["points"] > n:
                _log(f"note: the campaign already has {added['points']} points; a design never shrinks, --n {n} "
                     f"keeps them all")
            if added["new_points"] or added["new_runs"]:
                _log(f"design: {added['points']} points ({added['new_points']} new), {added['new_runs']} new "
                     f"run(s) queued")
            started, t0 = utc_now(), time.perf_counter()
            res = run_campaign(store, sim, workers=a.workers, threads_per_run=a.threads_per_run,
                               scheduler=a.scheduler, progress=_progress(a), retry_failed=a.retry_failed,
                               log=_log)
            entry = {"command": "bayescal " + " ".join(a.argv), "started_at": started, "finished_at": utc_now(),
                     "wall_s": time.perf_counter() - t0, "host": socket.gethostname(),
                     "platform": platform.platform(), "cpu": platform.processor() or platform.machine(),
                     "cores": available_cores(), "python": platform.python_version(),
                     "bayescal_version": __version__, "simulator": spec, **res}
            entry["dem_versions"] = sorted({r.dem_version or "?" for r in store.runs("done")})
            store.append_history(entry)
        _print_status(store, a.json)
        return _design_exit(store)


def _print_status(store, as_json: bool, last_command: bool = False) -> None:
    """The campaign's status on stdout: the text of ``design --status``, or with ``--json`` the same as one
    JSON document (:meth:`CampaignStore.status`, with ``last_design_command``)."""
    h = store.history()[-1] if last_command and store.history() else None
    if as_json:
        last = None if h is None else {k: h.get(k) for k in ("command", "finished_at", "host", "wall_s")}
        _print_json({**store.status(), "last_design_command": last})
        return
    print(store.status_text())
    if h is not None:
        print(f"  last design command: {h.get('command')} ({h.get('finished_at', '?')}, {h.get('host', '?')}, "
              f"{h.get('wall_s', 0):.0f} s)")


def _refine(a: argparse.Namespace, exp, out: Path) -> int:
    from bayescal.inference.refine import default_out_dir, refine_campaign
    from bayescal.campaign.store import CampaignStore, utc_now
    from bayescal.campaign.trust import stored_simulator

    if a.n is None:
        raise BayescalError("--refine needs --n M: the number of points each round adds")
    out_dir = a.refine_out or default_out_dir(a.refine)
    why = unwritable_reason(out_dir, folder=True)
    if why:
        raise BayescalError(f"cannot write the refinement into {out_dir}: {why}; choose another --refine-out")
    if out is None or not Path(out).exists():
        raise BayescalError(f"campaign store not found: {out}; run `bayescal design {a.target}` first")
    with CampaignStore.open(out, read_only=False) as store:
        store.check_experiment(exp)
        spec = a.simulator or store.meta().get("simulator", "dem")
        store.check_simulator(spec)
        # the options (a command) are those of the config given; a simulator the store names is vetted
        sim = stored_simulator(spec, exp, source=str(out), spec_from_record=spec not in (a.simulator,
                               exp.simulator.name), options_from_record=False, allowed=a.use_stored_simulator,
                               hint="name the simulator yourself with --simulator SPEC", log=_log)
        table = refine_campaign(store, exp, a.refine, a.n, rounds=a.rounds, target_ratio=a.target_ratio,
                                out_dir=out_dir, simulator=sim, workers=a.workers,
                                threads_per_run=a.threads_per_run, scheduler=a.scheduler,
                                progress=_progress(a), log=_log)
        store.append_history({"command": "bayescal " + " ".join(a.argv), "finished_at": utc_now(),
                              "host": socket.gethostname(), "refinement": table})
        _print_status(store, a.json)
        return _design_exit(store)


def _joint_posterior(path: str):
    """The joint posterior at ``path`` (:mod:`bayescal.joint.posterior`), or None for a single experiment's."""
    from bayescal.joint.posterior import joint_posterior

    return joint_posterior(path)


def cmd_validate(a: argparse.Namespace) -> int:
    from bayescal.diagnostics.validate import run_validation
    from bayescal.reporting.plots import validation_plot

    jp = _joint_posterior(a.posterior)
    if jp is not None:  # every experiment's simulator, then: one set reproducing them all?
        from bayescal.diagnostics.joint import validate_joint

        doc = validate_joint(jp, a.k, a.out, simulator=a.simulator, experiment=a.experiment, k_outside=a.k_outside,
                             replicates=a.replicates, references=not a.no_references, workers=a.workers,
                             threads_per_run=a.threads_per_run, scheduler=a.scheduler,
                             use_stored_simulator=a.use_stored_simulator, progress=_progress(a), log=_log,
                             figures=validation_plot)
        for line in doc["lines"] + doc["files"]:
            print(line)
        return 1 if doc["not_run"] else 0
    res = run_validation(a.posterior, a.k, a.out, k_outside=a.k_outside, replicates=a.replicates,
                         references=not a.no_references,
                         workers=a.workers, threads_per_run=a.threads_per_run, scheduler=a.scheduler,
                         simulator=a.simulator, experiment=a.experiment,
                         use_stored_simulator=a.use_stored_simulator, progress=_progress(a), log=_log,
                         figures=validation_plot)
    print(Path(res["files"][-1]).read_text())
    for f in res["files"]:
        print(f)
    return 0


def cmd_export(a: argparse.Namespace) -> int:
    from bayescal.campaign.store import CampaignStore

    with CampaignStore.open(a.campaign, read_only=True) as store:
        if a.csv:
            n = store.export_csv(a.csv)
            _log(f"wrote {n} run(s) to {a.csv}")
        if a.netcdf:
            n = store.export_netcdf(a.netcdf)
            _log(f"wrote {n} run(s) to {a.netcdf}")
    return 0


def cmd_fit(a: argparse.Namespace) -> int:
    from bayescal.inference.netcdf import summary_table
    from bayescal.inference.posterior import fit_campaign, fit_settings
    from bayescal.joint.config import is_joint_file

    if _is_config(a.target) and is_joint_file(a.target):  # a [joint] file: several experiments in one fit
        from bayescal.joint.config import load_joint
        from bayescal.joint.fit import fit_joint

        cfg = load_joint(a.target)
        exp = cfg.experiment
        fs = fit_settings(exp, walkers=a.walkers, max_steps=a.max_steps, block_steps=a.block_steps, seed=a.seed,
                          ensembles=a.ensembles)
        out = a.out
        out.parent.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        idata, res, _ = fit_joint(cfg, out, settings=fs, progress=False, log=_log)
    else:
        store, exp = _campaign_for(a.target)
        fs = fit_settings(exp, walkers=a.walkers, max_steps=a.max_steps, block_steps=a.block_steps, seed=a.seed,
                          ensembles=a.ensembles)
        out = a.out
        out.parent.mkdir(parents=True, exist_ok=True)  # like `plot --out`, make the folder
        t0 = time.perf_counter()
        with store:
            idata, res = fit_campaign(store, exp, out, progress=False, log=_log, settings=fs)
    table = summary_table(idata, exp.names)
    if a.json:
        _print_json(_fit_document(idata, res, table, out))
    else:
        import pandas as pd

        with pd.option_context("display.width", 120, "display.max_columns", 20):
            print(table.to_string())
        print(res.summary())  # the status line and the cross-ensemble R-hat / ESS table with its verdict
    _log(f"wrote {out} and {out.with_suffix('.surrogate.json')} in {time.perf_counter() - t0:.1f} s")
    return 0 if res.converged else 1


def _fit_document(idata, res, table, out: Path) -> dict:
    """``bayescal fit --json``: the posterior summary table, the convergence numbers and verdict, and the
    prior-data check, as one document (the numbers the text output prints)."""
    from bayescal.inference.convergence import ESS_MIN, RHAT_MAX

    dg = res.diagnostics
    ok = dg.ok_per_parameter
    return {
        "posterior": str(out), "surrogate": str(out.with_suffix(".surrogate.json")), "converged": res.converged,
        "status": res.status_line(),
        "summary": {str(v): dict(row) for v, row in table.to_dict(orient="index").items()},
        "convergence": {"ok": dg.ok, "reached_autocorr_target": res.reached_target, "ensembles": dg.ensembles,
                        "walkers": res.walkers, "kept_draws": dg.draws, "rhat_max": RHAT_MAX, "ess_min": ESS_MIN,
                        "parameters": {n: {"r_hat": dg.rhat[j], "ess_bulk": dg.ess_bulk[j],
                                           "ess_tail": dg.ess_tail[j], "ok": bool(ok[j])}
                                       for j, n in enumerate(dg.names)}},
        "prior_data_check": json.loads(idata.posterior.attrs["prior_data_check"]),
    }


def cmd_export_sets(a: argparse.Namespace) -> int:
    from bayescal.reporting.export_sets import default_out_dir, export_sets

    out = a.out or default_out_dir(a.posterior)
    why = unwritable_reason(out, folder=True)
    if why:
        raise BayescalError(f"cannot write the sets into {out}: {why}; choose another --out")
    jp = _joint_posterior(a.posterior)
    if jp is not None:  # every experiment's predicted value and conventions, per set
        from bayescal.reporting.joint import export_sets_joint

        res = export_sets_joint(jp, out, n_members=a.n_members, validation=a.validation, log=_log)
    else:
        res = export_sets(a.posterior, out, n_members=a.n_members, validation=a.validation, log=_log)
    print(res["table"])
    for f in res["files"]:
        print(f)
    return 0


def cmd_plot(a: argparse.Namespace) -> int:
    from bayescal.reporting.plots import plot_all

    which = a.only.split(",") if a.only else None
    jp = _joint_posterior(a.posterior)
    if jp is not None:  # each experiment's figures into OUT/KEY/
        from bayescal.reporting.joint import plot_joint

        files = plot_joint(jp, a.out, which)
    else:
        files = plot_all(a.posterior, a.out, which=which)
    for f in files:
        print(f)
    return 0


def cmd_analyse(a: argparse.Namespace) -> int:
    from bayescal.diagnostics.analysis import analyse_posterior
    from bayescal.reporting.plots import analysis_figures

    jp = _joint_posterior(a.posterior)
    if jp is not None:  # each experiment's analysis into OUT/KEY/, then the joint checks
        from bayescal.diagnostics.joint import analyse_joint

        res = analyse_joint(jp, a.out, n_base=a.n_base, seed=a.seed, log=_log, figures=analysis_figures)
    else:
        res = analyse_posterior(a.posterior, a.out, n_base=a.n_base, seed=a.seed, log=_log, figures=analysis_figures)
    for s in res["verdict"]["sentences"]:
        print(s)
    for f in res["files"]:
        print(f)
    return 0


def cmd_report(a: argparse.Namespace) -> int:
    from bayescal.campaign.store import open_target
    from bayescal.inference.posterior import fit_settings
    from bayescal.reporting.report import build_report

    from bayescal.joint.config import is_joint_file, load_joint

    settings = None
    if is_joint_file(a.target):  # a joint file: the joint section, then each experiment's report
        from bayescal.reporting.joint import build_joint_report

        if a.posterior is None:
            settings = fit_settings(load_joint(a.target).experiment, walkers=a.walkers, max_steps=a.max_steps,
                                    block_steps=a.block_steps, seed=a.seed, ensembles=a.ensembles)
        res = build_joint_report(a.target, a.out, posterior=a.posterior, validation_dir=a.validation,
                                 analysis_dir=a.analysis, log=_log, settings=settings, analyse=not a.no_analysis)
        for key in ("html", "markdown", "files_dir"):
            print(res[key])
        return 0
    if a.posterior is None:
        store, exp = open_target(a.target)
        store.close()
        settings = fit_settings(exp, walkers=a.walkers, max_steps=a.max_steps, block_steps=a.block_steps, seed=a.seed,
                                ensembles=a.ensembles)
    res = build_report(a.target, a.out, posterior=a.posterior, validation_dir=a.validation, analysis_dir=a.analysis,
                       log=_log, settings=settings, analyse=not a.no_analysis)
    for key in ("html", "markdown", "files_dir"):
        print(res[key])
    return 0


def cmd_plan(a: argparse.Namespace) -> int:
    from bayescal.planning.plan import plan_experiments

    doc = plan_experiments(a.posterior, a.candidates, n_outer=a.draws, n_inner=a.inner, seed=a.seed,
                           quantity=a.quantity, progress=_progress(a), log=_log)
    print(doc["table"])
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        atomic.write_text(a.json, json.dumps(_json_safe(doc), indent=2, allow_nan=False) + "\n")
        _log(f"wrote {a.json}")
    return 0


def cmd_gain(a: argparse.Namespace) -> int:
    from bayescal.planning.gain import posterior_gain

    doc = posterior_gain(a.before, a.after)
    print(f"KL(after || before) = {doc['kl_nats']:.3f} +- {doc['mc_se_nats']:.3f} nats over "
          f"{', '.join(doc['parameters'])} (kNN estimate on {doc['n_after']} and {doc['n_before']} independent "
          f"draws; full minus half-set estimate {doc['full_minus_half_nats']:+.3f})")
    for n in doc["parameters"]:
        print(f"  {n}: sd {doc['sd_before'][n]:.4g} -> {doc['sd_after'][n]:.4g}")
    if a.json:
        atomic.write_text(a.json, json.dumps(_json_safe(doc), indent=2, allow_nan=False) + "\n")
    return 0


def _add_plan_parser(sub) -> None:
    """The `plan` subcommand's arguments (bayescal.planning)."""
    from bayescal.planning.plan import DEFAULT_INNER, DEFAULT_OUTER

    pn = sub.add_parser("plan", help="rank candidate experiments by the information each is expected to give "
                                     "(EIG, nats) about the posterior's parameters",
                        description="For each candidate of CANDIDATES.toml (its experiment file, campaign and "
                                    "measurement uncertainty; docs/planning.md): the expected information gain "
                                    "about the parameters by nested Monte Carlo over the posterior's draws, with "
                                    "its Monte Carlo standard error, the expected posterior sd of every parameter "
                                    "after it and the DEM runs its surrogate rests on. A candidate without a "
                                    "campaign of >= 16 runs is reported with what it needs.")
    pn.add_argument("posterior", metavar="POSTERIOR.nc")
    pn.add_argument("candidates", metavar="CANDIDATES.toml")
    pn.add_argument("--draws", type=_int_at_least(2), default=DEFAULT_OUTER, metavar="N",
                    help="outer posterior draws (simulated measurements) per candidate (default: %(default)s)")
    pn.add_argument("--inner", type=_int_at_least(20), default=DEFAULT_INNER, metavar="M",
                    help="inner posterior draws, disjoint from the outer ones (default: %(default)s)")
    pn.add_argument("--seed", type=_int_at_least(0), default=0, help="seed of the draws (default: %(default)s)")
    pn.add_argument("--quantity", metavar="EXPR", help="also the EIG about this derived quantity of the parameters, "
                                                       "e.g. rho or 'rho * (1 - mu0)' (Gaussian form)")
    pn.add_argument("--json", type=OUT_FILE, metavar="OUT", help="write the ranking as one JSON document to OUT")
    pn.add_argument("--no-progress", action="store_true", help="no progress bar")
    pn.set_defaults(func=cmd_plan)
    pg = sub.add_parser("gain", help="the information a fitted measurement gave: KL(after || before) between two "
                                     "posterior files, to set beside plan's prediction (docs/planning.md)")
    pg.add_argument("before", metavar="BEFORE.nc")
    pg.add_argument("after", metavar="AFTER.nc")
    pg.add_argument("--json", type=OUT_FILE, metavar="OUT", help="also write it as JSON to OUT")
    pg.set_defaults(func=cmd_gain)


def _verbosity(p: argparse.ArgumentParser, default: int | str) -> None:
    """-q / -v on the main parser (``default`` 0) and on each subcommand (``default`` SUPPRESS, so that
    ``bayescal -q design ...`` and ``bayescal design ... -q`` both work)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", dest="verbosity", action="store_const", const=-1, default=default,
                   help="only warnings, errors and the results: no progress lines or bars")
    g.add_argument("-v", "--verbose", dest="verbosity", action="store_const", const=1, default=default,
                   help="debug lines too (e.g. each finished run)")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="bayescal", description="Bayesian calibration of DEM contact parameters against a measured "
                "silo discharge rate. Results go to stdout; progress, notes and warnings to stderr.",
                epilog=EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"bayescal {__version__}")
    _verbosity(p, 0)
    sub = p.add_subparsers(dest="command", required=True,
                           metavar="{design,validate,export,fit,export-sets,plot,analyse,report,plan,gain}")

    d = sub.add_parser("design", help="run (or resume / extend) a Latin-hypercube design of simulator runs",
                       description="Run a design campaign; rerunning the same command resumes it, a larger --n "
                                   "extends it. With --status, summarise a campaign.")
    d.add_argument("target", metavar="CONFIG|CAMPAIGN", help="experiment TOML (or, with --status, a campaign store)")
    d.add_argument("--n", type=_int_at_least(1), metavar="N", help="number of design points (default: [design] n)")
    d.add_argument("--out", type=OUT_FILE, metavar="CAMPAIGN",
                   help="campaign store (default: [design] store of the config)")
    d.add_argument("--replicates", type=_int_at_least(1), metavar="R",
                   help="runs with different seeds at each replicated point (default: [design] replicates)")
    d.add_argument("--replicated-points", type=_int_at_least(0), metavar="K",
                   help="the first K points get the replicates (default: [design] replicated_points, else all)")
    d.add_argument("--workers", type=_int_at_least(1), metavar="W",
                   help="parallel runs (default: cores / threads per run)")
    d.add_argument("--threads-per-run", type=_int_at_least(1), metavar="T",
                   help="threads given to each run (default: cores / workers)")
    d.add_argument("--scheduler", metavar="ADDRESS", help="send runs to this Dask distributed scheduler")
    d.add_argument("--status", action="store_true", help="summarise the campaign and exit")
    d.add_argument("--json", action="store_true", help="the status (with --status, or after the runs) as one JSON "
                                                       "document on stdout")
    d.add_argument("--retry-failed", action="store_true", help="run failed runs again")
    d.add_argument("--no-progress", action="store_true", help="no progress bar")
    d.add_argument("--simulator", metavar="SPEC", help=SIMULATOR_HELP)
    d.add_argument("--use-stored-simulator", action="store_true", help=STORED_HELP)
    d.add_argument("--refine", metavar="posterior.nc",
                   help="sequential refinement: add --n M points per round where the surrogate is least sure inside "
                        "this posterior's 95 %% region, refit, repeat (see --rounds, --target-ratio)")
    d.add_argument("--rounds", type=_int_at_least(1), default=3, metavar="R",
                   help="refinement rounds at most (default: %(default)s)")
    d.add_argument("--target-ratio", type=_positive_float, default=0.25, metavar="F",
                   help="stop once the surrogate sd in the posterior region is below F x the sd the likelihood "
                        "keeps with a perfect surrogate (measurement, correction, discrepancy; default: %(default)s)")
    d.add_argument("--refine-out", type=OUT_FOLDER, metavar="DIR",
                   help="folder for the rounds' posteriors and the refinement table (default: <posterior>-refine/)")
    d.set_defaults(func=cmd_design)

    v = sub.add_parser("validate", help="rerun the simulator at spread-out posterior members, points outside the "
                                        "posterior and the reference sets",
                       description="Pick K posterior draws as different as the posterior allows (max-min spread in "
                                   "the unit box, both ends of the ridge), M prior-box points far outside its 95 % "
                                   "region, add the experiment's reference sets, run them (resumable store "
                                   "DIR/validation.sqlite) and give two verdicts: does the simulator confirm the "
                                   "surrogate (z-scores at all points: an emulator check, the correction cancels) and "
                                   "does each posterior member reproduce the measurement (band check). Writes "
                                   "validation.json/.csv/.md and a figure into DIR. The whole chain (correction x "
                                   "surrogate against runs of the fine model) is checked by `python -m "
                                   "studies.fidelity chain-series` / `chain-check` (docs/calibration.md).")
    v.add_argument("posterior", metavar="posterior.nc")
    v.add_argument("--k", type=_int_at_least(1), required=True, metavar="K", help="number of posterior members to run")
    v.add_argument("--k-outside", type=_int_at_least(0), default=3, metavar="M",
                   help="prior-box points outside the posterior's 95 %% region to run (default: %(default)s)")
    v.add_argument("--replicates", type=_int_at_least(1), default=1, metavar="R",
                   help="runs (seeds) per point (default: %(default)s)")
    v.add_argument("--out", type=OUT_FOLDER, required=True, metavar="DIR")
    v.add_argument("--no-references", action="store_true", help="do not run the experiment's [references] sets")
    v.add_argument("--workers", type=_int_at_least(1), metavar="W",
                   help="parallel runs (default: cores / threads per run)")
    v.add_argument("--threads-per-run", type=_int_at_least(1), metavar="T", help="threads given to each run")
    v.add_argument("--scheduler", metavar="ADDRESS", help="send runs to this Dask distributed scheduler")
    v.add_argument("--simulator", metavar="SPEC", help="default: the simulator of the posterior's campaign")
    v.add_argument("--experiment", metavar="CONFIG.toml", help="the experiment file the posterior was fitted on: "
                   "its simulator (command, options) runs; without it a posterior's stored simulator that runs a "
                   "program or imports code outside bayescal is refused (docs/trust.md)")
    v.add_argument("--use-stored-simulator", action="store_true", help=STORED_HELP)
    v.add_argument("--no-progress", action="store_true", help="no progress bar")
    v.set_defaults(func=cmd_validate)

    e = sub.add_parser("export", help="export a campaign's runs to CSV or netCDF")
    e.add_argument("campaign", metavar="CAMPAIGN")
    e.add_argument("--csv", type=OUT_FILE, metavar="FILE")
    e.add_argument("--netcdf", type=OUT_FILE, metavar="FILE")
    e.set_defaults(func=cmd_export)

    f = sub.add_parser("fit", help="fit the surrogate and sample the posterior",
                       description="Fit the GP surrogate on a campaign's done runs and sample the posterior "
                                   "against the measurement (an experiment TOML uses its [design] store and its "
                                   "own measurement / priors). A joint file (a TOML with a [joint] table, "
                                   "docs/calibration.md) fits each of its experiments' surrogates on its own "
                                   "campaign and samples the joint posterior, with the per- and cross-experiment "
                                   "conflict checks.")
    f.add_argument("target", metavar="CAMPAIGN_OR_CONFIG", help="a campaign store, an experiment TOML, or a joint "
                                                                "TOML ([joint] table)")
    f.add_argument("--out", type=OUT_FILE, default="posterior.nc", metavar="posterior.nc",
                   help="netCDF output (default: %(default)s)")
    f.add_argument("--walkers", type=_int_at_least(2), help="emcee walkers: even, >= 2 x parameters + 2")
    f.add_argument("--block-steps", type=_int_at_least(50))
    f.add_argument("--max-steps", type=_int_at_least(50))
    f.add_argument("--seed", type=_int_at_least(0))
    f.add_argument("--ensembles", type=_int_at_least(1), metavar="E",
                   help="independent emcee ensembles; convergence is judged across them (default: [fit] ensembles, 4)")
    f.add_argument("--json", action="store_true", help="the posterior summary, convergence (R-hat, ESS) and the "
                                                       "prior-data check as one JSON document on stdout")
    f.set_defaults(func=cmd_fit)

    es = sub.add_parser("export-sets", help="the posterior median and spread-out members as DEM inputs: sets.csv / "
                                            ".json, LIGGGHTS fix property/global lines, an EDEM-style material table",
                        description="Write the posterior median and K members spread over the posterior's 95 % "
                                    "region (the points `bayescal validate --k K` runs), with their predicted rates "
                                    "(surrogate, corrected as in the likelihood), as DIR/sets.csv and sets.json, a "
                                    "LIGGGHTS snippet DIR/liggghts.in (one block per set) and DIR/edem_materials.csv.")
    es.add_argument("posterior", metavar="posterior.nc")
    es.add_argument("--out", type=OUT_FOLDER, metavar="DIR", help="output folder (default: <posterior stem>-sets/ "
                                                                   "beside the posterior)")
    es.add_argument("--n-members", type=_int_at_least(0), metavar="K",
                    help="members besides the median (default: the validation's --k, else 4)")
    es.add_argument("--validation", metavar="validation.json", help="the validation.json (or its folder) of "
                    "`bayescal validate` of this posterior: marks the members it ran and gives their DEM rates")
    es.set_defaults(func=cmd_export_sets)

    pl = sub.add_parser("plot", help="draw the figures of a posterior file (PNG and PDF)")
    pl.add_argument("posterior", metavar="posterior.nc")
    pl.add_argument("--out", type=OUT_FOLDER, required=True, metavar="DIR")
    pl.add_argument("--only", metavar="NAMES", help="comma-separated subset: corner,marginals,predictive,parity,"
                                                     "trace,solution_bands")
    pl.set_defaults(func=cmd_plot)

    an = sub.add_parser("analyse", help="what the measurement determines: Sobol' indices, posterior ridge, "
                                        "profile curves (analysis.json + figures)",
                        description="Global sensitivity (Sobol' S1 / ST of the surrogate rate over the prior box) "
                                    "and the shape of the posterior (correlations, principal axes, profile "
                                    "curves) of a posterior file and its surrogate (<stem>.surrogate.json).")
    an.add_argument("posterior", metavar="posterior.nc")
    an.add_argument("--out", type=OUT_FOLDER, required=True, metavar="DIR")
    an.add_argument("--n-base", type=_int_at_least(64), default=8192, metavar="N",
                    help="Sobol' base sample; N (d + 2) surrogate evaluations (default: %(default)s)")
    an.add_argument("--seed", type=_int_at_least(0), default=0, help="seed of the Sobol' sample (default: %(default)s)")
    an.set_defaults(func=cmd_analyse)

    rp = sub.add_parser("report", help="one self-contained HTML report (and a Markdown twin) of the calibration",
                        description="Write an HTML page with every figure embedded (and report.md beside it, its "
                                    "figures in report_files/): experiment, design runs, surrogate checks, posterior, "
                                    "validation, sensitivity and what the measurement determines. Without "
                                    "--posterior the campaign is fitted first, into <stem>_work/ next to the output; "
                                    "the simulator is never run.")
    rp.add_argument("target", metavar="CAMPAIGN_OR_CONFIG")
    rp.add_argument("--out", type=OUT_FILE, required=True, metavar="report.html")
    rp.add_argument("--posterior", metavar="posterior.nc", help="a posterior of this campaign (default: fit one)")
    rp.add_argument("--validation", metavar="DIR", help="folder with validation.json of `bayescal validate` "
                                                       "(default: a validation/ folder beside the posterior or report)")
    rp.add_argument("--analysis", metavar="DIR", help="folder with analysis.json (default: run the analysis)")
    rp.add_argument("--no-analysis", action="store_true", help="do not run the sensitivity analysis here")
    rp.add_argument("--walkers", type=_int_at_least(2), help="fit without --posterior: as `bayescal fit`")
    rp.add_argument("--block-steps", type=_int_at_least(50), help="as `bayescal fit`")
    rp.add_argument("--max-steps", type=_int_at_least(50), help="as `bayescal fit`")
    rp.add_argument("--seed", type=_int_at_least(0), help="as `bayescal fit`")
    rp.add_argument("--ensembles", type=_int_at_least(1), metavar="E", help="as `bayescal fit`")
    rp.set_defaults(func=cmd_report)
    _add_plan_parser(sub)
    for sp in sub.choices.values():
        _verbosity(sp, argparse.SUPPRESS)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    a = parser.parse_args(argv)
    a.argv = argv
    configure_logging(a.verbosity)
    if a.command == "export" and not (a.csv or a.netcdf):
        parser.error("export needs --csv FILE and/or --netcdf FILE")
    try:
        return a.func(a)
    except BayescalError as e:
        print(f"bayescal: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("bayescal: interrupted (completed runs are kept; rerun the same command to resume)", file=sys.stderr)
        return 130
    except Exception as e:
        if type(e).__name__ == "ConfigError":  # dem.config.ConfigError: a bad DEM config
            print(f"bayescal: error: DEM config: {e}", file=sys.stderr)
            return 2
        if isinstance(e, atomic.WriteError):  # an output not written (full disk, I/O error): nothing half-written
            print(f"bayescal: error: {e}", file=sys.stderr)
            return 2
        if isinstance(e, OSError):
            where = f"{e.filename}: " if e.filename else ""
            print(f"bayescal: error: {where}{e.strerror or e}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
