"""What the studies' runners (studies.fidelity, studies.agreement) share: their command line's common
subcommands, which runs are still to do, the per-run lock and the pool that runs them, a few at a time."""

from __future__ import annotations

import argparse
import os
import shutil
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Callable


def study_parser(doc: str, *, series_help: str, workers_help: str, analyse_help: str):
    """The command line every study runner has: ``status``, ``run`` (``--series``, ``--workers``,
    ``--retry-failed``) and ``analyse``. Returns the parser, its subparsers and the ``run`` subparser, for
    a study's own options."""
    ap = argparse.ArgumentParser(description=doc.split("\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=doc)
    sub = ap.add_subparsers(dest="command", required=True)
    sub.add_parser("status", help="done / failed / pending runs and their rates")
    run = sub.add_parser("run", help="run the runs that are not done yet, in priority order")
    run.add_argument("--series", nargs="*", help=series_help)
    run.add_argument("--workers", type=int, default=1, help=workers_help)
    run.add_argument("--retry-failed", action="store_true", help="rerun runs whose status is failed")
    sub.add_parser("analyse", help=analyse_help)
    return ap, sub, run


def print_status(doc: dict, runs: list, read_summary: Callable, describe: Callable) -> int:
    """Per series of a study: done / all, the failed runs, and ``describe(run, summary)`` of each done run."""
    for series in doc["series"]:
        items = [(r, read_summary(r)) for r in runs if r.series == series]
        done = [(r, s) for r, s in items if s and s["status"] == "ok"]
        failed = [r.name for r, s in items if s and s["status"] != "ok"]
        print(f"{series}: {len(done)}/{len(items)} done" + (f", failed: {', '.join(failed)}" if failed else ""))
        for r, s in done:
            print(f"  {r.name}: {describe(r, s)}")
    return 0


def runs_to_run(runs: list, read_summary: Callable, retry_failed: bool, wanted: Callable = lambda run: True) -> list:
    """The runs ``wanted`` selects that have no summary yet; with ``retry_failed`` also those whose summary
    says they failed, their folder removed first so that they start clean (a done run is never redone)."""
    todo = []
    for run in filter(wanted, runs):
        summary = read_summary(run)
        if summary is None or (retry_failed and summary["status"] != "ok"):
            if summary is not None:
                shutil.rmtree(run.folder)
            todo.append(run)
    return todo


def claim_run(folder: Path) -> Path | None:
    """A lock file beside the run's folder (O_EXCL, holding the pid), or None if a live process holds it:
    several runners (or --workers) never run the same run twice. A dead holder's lock is taken over."""
    lock = folder.with_name(folder.name + ".lock")
    lock.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            os.write(fd, str(os.getpid()).encode())
            os.close(fd)
            return lock
        except FileExistsError:
            try:
                os.kill(int(lock.read_text() or 0), 0)
                return None  # running in another live process
            except (ProcessLookupError, ValueError):
                lock.unlink(missing_ok=True)
    return None


def run_whole(folder: Path, is_done: Callable[[], bool], make: Callable[[Path], dict]) -> dict | str:
    """A run made in its folder's ``.partial`` sibling by ``make(tmp)`` (which returns its summary), under the
    folder's lock (`claim_run`), and moved into place whole: the folder appears with its summary or not at
    all; a killed run's partial folder is started afresh. Returns the summary, or the reason it was skipped
    ("skipped: ..."): another live process holds the run, or it was done meanwhile (``is_done()``)."""
    lock = claim_run(folder)
    if lock is None:
        return "skipped: another process is running it"
    try:
        if is_done():
            return "skipped: done meanwhile"
        tmp = folder.with_name(folder.name + ".partial")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        summary = make(tmp)
        os.replace(tmp, folder)
    finally:
        lock.unlink(missing_ok=True)
    return summary


def run_in_pool(todo: list, workers: int, task: Callable) -> int:
    """Run ``task(run)`` (picklable, returning (name, text)) for each run of ``todo`` in ``workers``
    processes, in order, printing each result as it arrives. A run whose task raises is reported at once,
    in one line with its name, and the others go on (a refused checkpoint of one run must not hide the
    rest until they end); returns the number of such runs."""
    t0 = time.time()
    failed = 0
    with ProcessPoolExecutor(workers) as pool:
        queue = list(todo)
        inflight: dict = {}
        while queue or inflight:
            while queue and len(inflight) < workers:
                run = queue.pop(0)
                inflight[pool.submit(task, run)] = getattr(run, "name", str(run))
            finished, _ = wait(inflight, return_when=FIRST_COMPLETED)
            for fut in finished:
                name = inflight.pop(fut)
                try:
                    name, text = fut.result()
                except Exception as exc:  # the run's own error; the pool itself is still sound
                    failed += 1
                    text = f"error: {type(exc).__name__}: {exc}"
                print(f"[{time.time() - t0:7.0f} s] {name}: {text}", flush=True)
    return failed
