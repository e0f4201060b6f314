"""Reliability (issue 13): concurrent creation and the campaign lock, read-only campaigns, output paths
checked before compute, one-line argument errors, a lost Dask scheduler, and honest exit statuses."""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import sqlite3
import subprocess
import time
from pathlib import Path

import pytest

from bayescal.cli import main
from bayescal.errors import BayescalError, SchedulerLostError, StoreError
from bayescal.campaign.runner import available_cores, run_campaign
from bayescal.campaign.store import CampaignStore, _process_token
from bayescal.testing import beverloo_ridge

from bayescal_helpers import PY, REPO, subprocess_env

SIM = ["--simulator", "bayescal.testing:beverloo_ridge", "--workers", "1", "--no-progress"]
RUNS_8 = 8 + 2  # --n 8 of the toy experiment: 2 replicated points with 2 replicates


def _err_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) >= 1 and "Traceback" not in "\n".join(err)
    return err[-1]


# ---- 1. concurrent `bayescal design` on a store that does not exist yet ----------------------------------
# Each racer imports everything first, says it is ready, and waits for the go file: the processes reach
# CampaignStore.create within about a millisecond of each other.
_RACER = """
import sys, time
from pathlib import Path
import bayescal.cli, bayescal.experiment.config, bayescal.campaign.runner, bayescal.campaign.store, bayescal.testing, scipy.stats, tqdm
go = Path(sys.argv[1])
Path(sys.argv[2]).touch()
while not go.exists():
    time.sleep(0.0005)
sys.exit(bayescal.cli.main(sys.argv[3:]))
"""


def _race(folder: Path, cfg: Path, racers: int, tag: str) -> dict:
    """Start `racers` design processes at once on a new store; check nothing was lost; return a summary."""
    store = folder / f"race-{tag}.sqlite"
    go = folder / f"go-{tag}"
    procs = []
    for k in range(racers):
        ready = folder / f"ready-{tag}-{k}"
        cmd = [PY, "-c", _RACER, str(go), str(ready), "design", str(cfg), "--n", "8", "--out", str(store), *SIM]
        procs.append((subprocess.Popen(cmd, cwd=REPO, env=subprocess_env(), stdout=subprocess.PIPE,
                                       stderr=subprocess.PIPE, text=True), ready))
    try:
        deadline = time.time() + 120
        while not all(ready.exists() for _, ready in procs):
            assert time.time() < deadline, "racers did not start"
            assert all(p.poll() is None for p, _ in procs), [p.communicate() for p, _ in procs]
            time.sleep(0.01)
        go.touch()
        outs = [(p.wait(timeout=120), *p.communicate()) for p, _ in procs]
    finally:
        for p, _ in procs:
            if p.poll() is None:
                p.kill()
    winners = [o for o in outs if o[0] == 0]
    refused = [o for o in outs if o[0] != 0]
    assert winners, outs
    for rc, _, err in refused:  # refused by the owner's lock, before changing anything
        assert rc == 2 and "another live process" in err.strip().splitlines()[-1], err
    c = sqlite3.connect(store)
    try:
        assert c.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        status = dict(c.execute("SELECT status, COUNT(*) FROM runs GROUP BY status").fetchall())
        hist = json.loads(c.execute("SELECT value FROM meta WHERE key = 'history'").fetchone()[0])
        owner = c.execute("SELECT value FROM meta WHERE key = 'owner'").fetchone()
    finally:
        c.close()
    assert status == {"done": RUNS_8}, (status, outs)
    for _, out, _ in winners:  # what every winner reported done is on disk
        reported = int(re.search(r"done: (\d+)", out).group(1))
        assert reported == RUNS_8
    assert len(hist) == len(winners) and sum(h["done"] for h in hist) == RUNS_8  # each run done once
    assert owner is None  # the lock was given back
    assert not list(folder.glob(f"race-{tag}.sqlite.creating-*"))
    return {"winners": len(winners), "refused": len(refused), "done": status["done"]}


def _races(tmp_path, write_experiment, tries: int) -> list[dict]:
    cfg = write_experiment()
    return [_race(tmp_path, cfg, racers, f"{racers}-{t}") for racers in (2, 3) for t in range(tries)]


def test_concurrent_design_creates_one_store_and_loses_nothing(tmp_path, write_experiment):
    results = _races(tmp_path, write_experiment, tries=2)
    assert len(results) == 4 and all(r["done"] == RUNS_8 for r in results)


@pytest.mark.slow
def test_concurrent_design_stress(tmp_path, write_experiment):
    results = _races(tmp_path, write_experiment, tries=20)
    print(f"{len(results)} races (2 and 3 processes), {sum(r['refused'] for r in results)} refusals, "
          f"every run of every race done and recorded once")


def test_a_refused_design_changes_nothing(tmp_path, write_experiment, capsys):
    cfg = write_experiment()
    store = tmp_path / "c.sqlite"
    assert main(["design", str(cfg), "--n", "8", "--out", str(store), *SIM]) == 0
    # another live process (pytest's parent) holds the campaign
    raw = sqlite3.connect(store, isolation_level=None)
    raw.execute("INSERT INTO meta(key, value) VALUES ('owner', ?)", (_process_token(os.getppid()),))
    capsys.readouterr()
    assert main(["design", str(cfg), "--n", "10", "--out", str(store), *SIM]) == 2
    assert "another live process" in _err_line(capsys)
    assert raw.execute("SELECT COUNT(*) FROM points").fetchone()[0] == 8  # not extended before the refusal
    assert raw.execute("SELECT COUNT(*) FROM runs").fetchone()[0] == RUNS_8
    # a holder that no longer exists is taken over
    raw.execute("UPDATE meta SET value = ? WHERE key = 'owner'", (f"{socket.gethostname()}:999999999:1.000",))
    raw.close()
    assert main(["design", str(cfg), "--n", "10", "--out", str(store), *SIM]) == 0
    with CampaignStore.open(store) as st:
        assert st.counts()["done"] == RUNS_8 + 2 and "owner" not in st.meta()


def test_the_lock_is_reentrant_and_refuses_a_live_holder(tmp_path, toy_experiment):
    st = CampaignStore.create(tmp_path / "c.sqlite", toy_experiment)
    with st.lock():
        with st.lock():
            assert st.meta()["owner"] == st.owner
        assert st.meta()["owner"] == st.owner  # the inner block does not give it back
    assert "owner" not in st.meta()
    st._tx([("INSERT INTO meta(key, value) VALUES ('owner', ?)", (_process_token(os.getppid()),))])
    with pytest.raises(StoreError, match="another live process"):
        with st.lock():
            pass
    with pytest.raises(StoreError, match="another live process"):  # and so is running the campaign
        run_campaign(st, beverloo_ridge, workers=1, progress=False, log=lambda s: None)


# ---- 2. read-only campaigns ---------------------------------------------------------------------------
def test_read_only_open_and_the_commands_that_use_it(tmp_path, toy_experiment, monkeypatch):
    st = CampaignStore.create(tmp_path / "c.sqlite", toy_experiment)
    st.ensure_design(toy_experiment, 3, 1, None)
    st.close()
    ro = CampaignStore.open(tmp_path / "c.sqlite")  # reading is the default
    assert ro.read_only and len(ro.runs()) == 3
    with pytest.raises(StoreError, match="opened read-only"):
        ro.ensure_design(toy_experiment, 4, 1, None)
    ro.close()
    # fit, export, design --status and report open read-only
    from bayescal.reporting.report import open_target

    modes = []
    real_open = CampaignStore.open.__func__

    def spy(cls, path, read_only=True):
        modes.append(read_only)
        return real_open(cls, path, read_only)

    monkeypatch.setattr(CampaignStore, "open", classmethod(spy))
    assert main(["design", str(tmp_path / "c.sqlite"), "--status"]) == 0
    assert main(["export", str(tmp_path / "c.sqlite"), "--csv", str(tmp_path / "r.csv")]) == 0
    assert main(["fit", str(tmp_path / "c.sqlite"), "--out", str(tmp_path / "p.nc")]) == 2  # too few runs
    open_target(tmp_path / "c.sqlite")[0].close()
    assert modes == [True, True, True, True]


def _without_write_access() -> list[str]:
    """A command prefix that runs a child which cannot write where the permission bits say so. As root
    (where chmod blocks nothing) the child drops the capabilities that override them."""
    if os.geteuid() != 0:
        return []
    setpriv = shutil.which("setpriv")
    if setpriv is None:
        pytest.skip("running as root without setpriv: cannot make a folder unwritable to the test")
    return [setpriv, "--bounding-set", "-dac_override,-dac_read_search,-fowner"]


@pytest.fixture
def read_only_campaign(tmp_path, write_experiment):
    """A done 8-point campaign (WAL checkpointed, no -wal / -shm) in a folder made read-only."""
    cfg = write_experiment()
    folder = tmp_path / "ro"
    folder.mkdir()
    store = folder / "c.sqlite"
    assert main(["design", str(cfg), "--n", "8", "--out", str(store), *SIM]) == 0
    assert not Path(f"{store}-wal").exists()
    folder.chmod(0o555)
    try:
        yield store
    finally:
        folder.chmod(0o755)


def test_read_only_commands_work_in_a_read_only_folder(read_only_campaign, tmp_path):
    prefix = _without_write_access()
    store = read_only_campaign
    env = subprocess_env()

    def run(*args):
        return subprocess.run([*prefix, PY, "-m", "bayescal", *args], cwd=REPO, env=env, capture_output=True,
                              text=True, timeout=300)

    probe = subprocess.run([*prefix, PY, "-c", f"import os; print(os.access({str(store.parent)!r}, os.W_OK))"],
                           capture_output=True, text=True)
    assert probe.stdout.strip() == "False"  # the child really cannot write there
    r = run("design", str(store), "--status")
    assert r.returncode == 0 and f"done: {RUNS_8}" in r.stdout, r.stderr
    r = run("export", str(store), "--csv", str(tmp_path / "runs.csv"))
    assert r.returncode == 0 and len((tmp_path / "runs.csv").read_text().splitlines()) == RUNS_8 + 1, r.stderr
    r = run("fit", str(store), "--out", str(tmp_path / "p.nc"), "--walkers", "16", "--max-steps", "300",
            "--block-steps", "300")
    assert r.returncode in (0, 1) and (tmp_path / "p.nc").exists(), r.stderr
    # ... while writing there is refused in one line before the fit, not after it
    r = run("fit", str(store), "--out", str(store.parent / "p.nc"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "not writable" in r.stderr
    assert sorted(p.name for p in store.parent.iterdir()) == ["c.sqlite"]


# ---- 3. output paths checked before any compute -------------------------------------------------------
@pytest.mark.parametrize("argv", [
    ["fit", "{store}", "--out", "{blocker}/p.nc"],
    ["fit", "{store}", "--out", ""],
    ["fit", "{store}", "--out", "{folder}"],
    ["export", "{store}", "--csv", "{blocker}/runs.csv"],
    ["export", "{store}", "--netcdf", "  "],
    ["report", "{store}", "--out", "{blocker}/r.html"],
    ["validate", "{store}", "--k", "2", "--out", "{blocker}/v"],
    ["plot", "{store}", "--out", "{blocker}"],
    ["analyse", "{store}", "--out", "{blocker}/a/b"],
    ["design", "{cfg}", "--refine", "{store}", "--n", "2", "--refine-out", "{blocker}/r"],
])
def test_unwritable_outputs_are_refused_before_any_compute(tmp_path, write_experiment, capsys, monkeypatch, argv):
    import bayescal.inference.netcdf
    import bayescal.inference.posterior

    def no_compute(*a, **k):
        raise AssertionError("computed before checking the output path")

    monkeypatch.setattr(bayescal.inference.posterior, "fit_campaign", no_compute)
    monkeypatch.setattr(bayescal.inference.netcdf, "load_posterior", no_compute)
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    (tmp_path / "folder").mkdir()
    subs = {"store": str(tmp_path / "c.sqlite"), "blocker": str(blocker), "folder": str(tmp_path / "folder"),
            "cfg": str(write_experiment())}
    with pytest.raises(SystemExit) as e:
        main([a.format(**subs) for a in argv])
    assert e.value.code == 2
    line = _err_line(capsys)
    assert line.startswith("bayescal: error: argument") and ("cannot write" in line or "empty name" in line)
    assert "a-file" in line or "empty name" in line or "folder" in line


def test_unwritable_reason():
    from bayescal.cli import unwritable_reason

    assert unwritable_reason(Path(__file__), folder=True) == f"{Path(__file__)} is a file, not a folder"
    assert unwritable_reason(Path(__file__).parent / "new" / "deeper", folder=True) is None


def test_default_refine_out_is_checked_too(tmp_path, write_experiment, capsys):
    blocker = tmp_path / "post-refine"
    blocker.write_text("a file where the refinement folder would go")
    assert main(["design", str(write_experiment()), "--refine", str(tmp_path / "post.nc"), "--n", "2"]) == 2
    line = _err_line(capsys)
    assert "post-refine is a file" in line and "--refine-out" in line


# ---- 4. arguments validated at the boundary -----------------------------------------------------------
@pytest.mark.parametrize("argv, what", [
    (["fit", "{store}", "--max-steps", "0"], "--max-steps: must be >= 50"),
    (["fit", "{store}", "--block-steps", "0"], "--block-steps: must be >= 50"),
    (["fit", "{store}", "--walkers", "1"], "--walkers: must be >= 2"),
    (["fit", "{store}", "--seed", "-1"], "--seed: must be >= 0"),
    (["fit", "{store}", "--seed", "x"], "--seed: expected an integer"),
    (["design", "{cfg}", "--n", "0"], "--n: must be >= 1"),
    (["design", "{cfg}", "--replicates", "0"], "--replicates: must be >= 1"),
    (["design", "{cfg}", "--workers", "0"], "--workers: must be >= 1"),
    (["design", "{cfg}", "--threads-per-run", "0"], "--threads-per-run: must be >= 1"),
    (["design", "{cfg}", "--target-ratio", "0"], "--target-ratio: must be > 0"),
    (["design", "{cfg}", "--rounds", "0"], "--rounds: must be >= 1"),
    (["validate", "{store}", "--k", "0", "--out", "{tmp}/v"], "--k: must be >= 1"),
    (["validate", "{store}", "--k", "2", "--replicates", "0", "--out", "{tmp}/v"], "--replicates: must be >= 1"),
    (["analyse", "{store}", "--out", "{tmp}/a", "--n-base", "10"], "--n-base: must be >= 64"),
    (["report", "{store}", "--out", "{tmp}/r.html", "--max-steps", "0"], "--max-steps: must be >= 50"),
])
def test_bad_arguments_are_one_line_exit_2(tmp_path, write_experiment, capsys, argv, what):
    subs = {"store": str(tmp_path / "c.sqlite"), "cfg": str(write_experiment()), "tmp": str(tmp_path)}
    cheap = SIM if argv[0] == "design" else []  # never the DEM, should a check be missing
    with pytest.raises(SystemExit) as e:
        main([a.format(**subs) for a in argv] + cheap)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("bayescal: error: argument ") and what in err, err
    assert not (tmp_path / "toy_campaign.sqlite").exists()


def test_walkers_and_cores_are_checked_before_any_change(tmp_path, write_experiment, capsys):
    cfg = write_experiment()
    assert main(["design", str(cfg), "--threads-per-run", str(available_cores() + 1), *SIM[:2]]) == 2
    assert "cores" in _err_line(capsys)
    assert not (tmp_path / "toy_campaign.sqlite").exists()  # refused before the store was made
    assert main(["design", str(cfg), "--n", "8", *SIM]) == 0
    capsys.readouterr()
    assert main(["fit", str(cfg), "--walkers", "6", "--out", str(tmp_path / "p.nc")]) == 2  # 4 parameters
    assert "--walkers must be even and >= 10" in _err_line(capsys)


def test_dask_threads_per_run_above_a_workers_cores_is_refused(tmp_path, toy_experiment):
    distributed = pytest.importorskip("distributed")
    st = CampaignStore.create(tmp_path / "c.sqlite", toy_experiment)
    st.ensure_design(toy_experiment, 4, 1, None)
    too_many = available_cores() + 1
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cl:
        with pytest.raises(BayescalError, match=f"--threads-per-run {too_many} exceeds the {available_cores()} "
                                                f"cores of Dask worker"):
            run_campaign(st, beverloo_ridge, scheduler=cl.scheduler_address, threads_per_run=too_many,
                         progress=False, log=lambda s: None)
    assert st.counts() == {"pending": 4, "running": 0, "done": 0, "failed": 0}  # nothing was sent


def _start(cmd: list[str], log: Path, **env: str) -> subprocess.Popen:
    return subprocess.Popen(cmd, cwd=REPO, env=subprocess_env(**env), stdout=log.open("w"), stderr=subprocess.STDOUT)


def test_a_lost_dask_scheduler_ends_in_one_line_and_the_store_is_fine(tmp_path, toy_experiment):
    import threading

    distributed = pytest.importorskip("distributed")
    from bayescal.testing import slow_beverloo

    sched_file = tmp_path / "scheduler.json"
    sched = _start([PY, "-m", "distributed.cli.dask_scheduler", "--port", "0", "--no-dashboard",
                    "--scheduler-file", str(sched_file)], tmp_path / "scheduler.log")
    worker = None
    try:
        deadline = time.time() + 60
        while not sched_file.exists():
            assert time.time() < deadline and sched.poll() is None, (tmp_path / "scheduler.log").read_text()
            time.sleep(0.1)
        worker = _start([PY, "-m", "distributed.cli.dask_worker", "--scheduler-file", str(sched_file),
                         "--nthreads", "1", "--no-dashboard"], tmp_path / "worker.log", BAYESCAL_TEST_SLEEP_S="0.3")
        path = tmp_path / "c.sqlite"
        st = CampaignStore.create(path, toy_experiment, simulator="bayescal.testing:slow_beverloo")
        st.ensure_design(toy_experiment, 12, 1, None)
        # a short reconnection timeout: the client gives the scheduler up after 2 s instead of 20 s
        client = distributed.Client(scheduler_file=str(sched_file), timeout="2s")
        client.wait_for_workers(1, timeout=60)
        address = client.scheduler.address
        done_at_kill = []

        def kill_the_scheduler_once_under_way():
            with CampaignStore.open(path) as watch:
                while watch.counts()["done"] < 2:
                    time.sleep(0.05)
                done_at_kill.append(watch.counts()["done"])
            sched.kill()

        killer = threading.Thread(target=kill_the_scheduler_once_under_way, daemon=True)
        killer.start()
        with pytest.raises(SchedulerLostError) as e:
            run_campaign(st, slow_beverloo, scheduler=client, progress=False, log=lambda s: None)
        killer.join(timeout=10)
        msg = str(e.value)
        assert e.value.exit_code == 3 and "\n" not in msg
        assert address in msg and "rerun the same command to resume" in msg
        c = st.counts()  # done runs kept, the one in flight back to pending, the lock given back
        assert c["running"] == 0 and c["done"] >= done_at_kill[0] and c["pending"] == 12 - c["done"]
        assert "owner" not in st.meta()
        client.close(timeout=2)
    finally:
        for p in (worker, sched):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(timeout=30)


def test_scheduler_lost_is_exit_3_and_documented(write_experiment, monkeypatch, capsys):
    import bayescal.cli as cli

    def lost(a):
        raise SchedulerLostError("lost the Dask scheduler tcp://x:1 (E): rerun the same command to resume")

    monkeypatch.setattr(cli, "cmd_design", lost)
    assert cli.main(["design", str(write_experiment())]) == 3
    assert _err_line(capsys) == ("bayescal: error: lost the Dask scheduler tcp://x:1 (E): rerun the same command "
                                 "to resume")
    assert "3    the Dask scheduler was lost" in cli.build_parser().format_help()


# ---- 5. failed runs make design fail; dead owners show as interrupted --------------------------------
def test_design_with_failed_runs_exits_1_and_names_retry(tmp_path, write_experiment, capsys):
    cfg = write_experiment(n=10)
    args = ["design", str(cfg), "--simulator", "bayescal.testing:flaky_beverloo", "--workers", "1", "--no-progress"]
    assert main(args) == 1
    err = capsys.readouterr().err
    failed = int(re.search(r"(\d+) run\(s\) failed", err).group(1))
    assert failed > 0 and "--retry-failed" in err
    assert main(args + ["--retry-failed"]) == 1  # the same seeds fail again: still said
    assert f"{failed} run(s) failed" in capsys.readouterr().err


def test_status_shows_runs_of_a_dead_owner_as_interrupted(tmp_path, toy_experiment, capsys):
    st = CampaignStore.create(tmp_path / "c.sqlite", toy_experiment)
    st.ensure_design(toy_experiment, 4, 1, None)
    ids = [r.run_id for r in st.pending()]
    dead = f"{socket.gethostname()}:999999999:1.000"
    st._tx([("UPDATE runs SET status = 'running', owner = ? WHERE run_id = ?", (dead, ids[0])),
            ("UPDATE runs SET status = 'running', owner = ? WHERE run_id = ?", (_process_token(os.getppid()), ids[1]))])
    assert main(["design", str(tmp_path / "c.sqlite"), "--status"]) == 0
    assert "pending: 2   running: 1   interrupted: 1" in capsys.readouterr().out
