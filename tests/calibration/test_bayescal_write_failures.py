"""Writes that fail cleanly (issue 29 item 3): every file bayescal writes goes to a temporary name beside its
final one (dem.atomic) and is renamed only when whole. A failed write (simulated: the flush to disk or the
library's own write raises ENOSPC / EIO / EROFS; and, as root, a real 64 KiB tmpfs) ends in one line naming the
file and the cause, exit 2, with no file under the final name and no temporary file left."""

from __future__ import annotations

import errno
import os
import sqlite3
import subprocess
import uuid
from pathlib import Path

import pytest

from bayescal_helpers import PY, subprocess_env

from bayescal.cli import main

SIM = ["--simulator", "bayescal.testing:beverloo_ridge", "--workers", "1"]
FIT = ["--walkers", "16", "--max-steps", "500", "--block-steps", "500"]


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """A 10-point campaign of the cheap simulator and its posterior."""
    from bayescal_helpers import experiment_text

    d = tmp_path_factory.mktemp("campaign")
    cfg = d / "toy.toml"
    cfg.write_text(experiment_text(n=10))
    assert main(["-q", "design", str(cfg), "--no-progress", *SIM]) == 0
    assert main(["-q", "fit", str(cfg), "--out", str(d / "posterior.nc"), *FIT]) in (0, 1)
    return d


def _fail_fsync(monkeypatch, code=errno.ENOSPC):
    """Every flush to disk fails with ``code``, as on a full (or failing, or read-only) disk."""
    def fsync(fd):
        raise OSError(code, os.strerror(code))

    monkeypatch.setattr(os, "fsync", fsync)


def _error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert err, "nothing on stderr"
    assert not any("Traceback" in line for line in err)
    return err[-1]


def _leftovers(folder: Path) -> list[str]:
    """Temporary files of dem.atomic (and the old .tmp names) left in ``folder``."""
    if not folder.exists():
        return []
    return sorted(p.name for p in folder.rglob("*") if p.name.endswith(".tmp") or ".tmp-" in p.name)


def _assert_clean_failure(rc, capsys, final: Path, cause="No space left on device (ENOSPC)"):
    line = _error_line(capsys)
    assert rc == 2
    assert line.startswith("bayescal: error: cannot write ") and str(final) in line and cause in line, line
    assert not final.exists(), f"{final} left under its final name"
    assert _leftovers(final.parent) == []


def test_fit_posterior_and_surrogate_all_or_none(campaign, tmp_path, monkeypatch, capsys):
    _fail_fsync(monkeypatch)
    out = tmp_path / "posterior.nc"
    rc = main(["-q", "fit", str(campaign / "toy.toml"), "--out", str(out), *FIT])
    _assert_clean_failure(rc, capsys, out)
    assert not out.with_suffix(".surrogate.json").exists()  # never a posterior without its surrogate, or one half


def test_fit_surrogate_failing_after_the_posterior_renames_neither(campaign, tmp_path, monkeypatch, capsys):
    calls = []
    real = os.fsync

    def fsync(fd):  # the posterior's bytes reach the disk, the surrogate's do not
        calls.append(fd)
        if len(calls) > 1:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    out = tmp_path / "posterior.nc"
    rc = main(["-q", "fit", str(campaign / "toy.toml"), "--out", str(out), *FIT])
    line = _error_line(capsys)
    assert rc == 2 and "surrogate.json" in line and "ENOSPC" in line
    assert not out.exists() and not out.with_suffix(".surrogate.json").exists()
    assert _leftovers(tmp_path) == []


@pytest.mark.parametrize("code, cause", [(errno.ENOSPC, "No space left on device (ENOSPC)"),
                                         (errno.EIO, "Input/output error (EIO)"),
                                         (errno.EROFS, "Read-only file system (EROFS)")])
def test_export_csv(campaign, tmp_path, monkeypatch, capsys, code, cause):
    _fail_fsync(monkeypatch, code)
    out = tmp_path / "runs.csv"
    rc = main(["export", str(campaign / "toy_campaign.sqlite"), "--csv", str(out)])
    _assert_clean_failure(rc, capsys, out, cause)


def test_export_netcdf(campaign, tmp_path, monkeypatch, capsys):
    _fail_fsync(monkeypatch)
    out = tmp_path / "runs.nc"
    rc = main(["export", str(campaign / "toy_campaign.sqlite"), "--netcdf", str(out)])
    _assert_clean_failure(rc, capsys, out)


def test_an_existing_file_is_kept_whole(campaign, tmp_path, monkeypatch, capsys):
    out = tmp_path / "runs.csv"
    out.write_text("the previous export\n")
    _fail_fsync(monkeypatch)
    rc = main(["export", str(campaign / "toy_campaign.sqlite"), "--csv", str(out)])
    assert rc == 2 and "ENOSPC" in _error_line(capsys)
    assert out.read_text() == "the previous export\n" and _leftovers(tmp_path) == []


def test_plot_library_write_failing_midway(campaign, tmp_path, monkeypatch, capsys):
    """matplotlib's own write stops half way (a truncated PNG is what the issue saw): nothing is left."""
    from matplotlib.figure import Figure

    real = Figure.savefig

    def savefig(self, fname, *args, **kwargs):
        real(self, fname, *args, **kwargs)
        with open(fname, "r+b") as fh:  # the file is there, cut short, when the disk fills
            fh.truncate(100)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(Figure, "savefig", savefig)
    figs = tmp_path / "figs"
    rc = main(["plot", str(campaign / "posterior.nc"), "--out", str(figs)])
    _assert_clean_failure(rc, capsys, figs / "corner.png")
    assert list(figs.glob("*.png")) == [] and list(figs.glob("*.pdf")) == []


def test_plot_flush_failing(campaign, tmp_path, monkeypatch, capsys):
    _fail_fsync(monkeypatch)
    figs = tmp_path / "figs"
    rc = main(["plot", str(campaign / "posterior.nc"), "--out", str(figs)])
    _assert_clean_failure(rc, capsys, figs / "corner.png")


def test_analyse(campaign, tmp_path, monkeypatch, capsys):
    _fail_fsync(monkeypatch)
    out = tmp_path / "analysis"
    rc = main(["-q", "analyse", str(campaign / "posterior.nc"), "--out", str(out), "--n-base", "64"])
    line = _error_line(capsys)
    assert rc == 2 and line.startswith("bayescal: error: cannot write ") and "ENOSPC" in line, line
    assert not any(out.glob("*.png")) and not (out / "analysis.json").exists() and _leftovers(out) == []


def test_report(campaign, tmp_path, monkeypatch, capsys):
    _fail_fsync(monkeypatch)
    out = tmp_path / "report" / "report.html"
    rc = main(["-q", "report", str(campaign / "toy.toml"), "--posterior", str(campaign / "posterior.nc"),
               "--out", str(out), "--no-analysis"])
    line = _error_line(capsys)
    assert rc == 2 and line.startswith("bayescal: error: cannot write ") and "ENOSPC" in line, line
    assert not out.exists() and _leftovers(out.parent) == []
    assert not [p for p in out.parent.rglob("*.png")]


def test_validate(campaign, tmp_path, monkeypatch, capsys):
    _fail_fsync(monkeypatch)
    out = tmp_path / "validation"
    rc = main(["-q", "validate", str(campaign / "posterior.nc"), "--k", "1", "--k-outside", "0", "--no-references",
               "--out", str(out), "--workers", "1", "--no-progress"])
    line = _error_line(capsys)
    assert rc == 2 and line.startswith(f"bayescal: error: cannot write {out}") and "ENOSPC" in line, line
    assert not any((out / n).exists() for n in ("validation.csv", "validation.json", "validation.md"))
    assert not any(out.glob("*.png")) and _leftovers(out) == []


def test_export_sets_all_or_none(campaign, tmp_path, monkeypatch, capsys):
    calls = []
    real = os.fsync

    def fsync(fd):  # sets.csv reaches the disk, sets.json does not: neither is renamed into place
        calls.append(fd)
        if len(calls) > 1:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    out = tmp_path / "sets"
    rc = main(["-q", "export-sets", str(campaign / "posterior.nc"), "--out", str(out)])
    _assert_clean_failure(rc, capsys, out / "sets.json")
    assert list(out.iterdir()) == []


def test_plan_json(campaign, tmp_path, monkeypatch, capsys):
    """`plan --json` through the same writer (the planning itself is not run: its result is stubbed)."""
    import bayescal.planning.plan as plan

    monkeypatch.setattr(plan, "plan_experiments", lambda *a, **k: {"table": "t", "ranked": []})
    cand = tmp_path / "c.toml"
    cand.write_text("")
    out = tmp_path / "plan.json"
    _fail_fsync(monkeypatch)
    rc = main(["plan", str(campaign / "posterior.nc"), str(cand), "--json", str(out)])
    _assert_clean_failure(rc, capsys, out)


class _FullAtCommit:
    """A connection whose COMMIT fails as SQLite's does on a full disk: it has rolled the transaction back
    itself (so a ROLLBACK after it fails with 'no transaction is active')."""

    def __init__(self, conn):
        self._conn = conn

    def execute(self, sql, *args):
        if sql.strip().upper() == "COMMIT":
            self._conn.execute("ROLLBACK")
            e = sqlite3.OperationalError("database or disk is full")
            e.sqlite_errorcode, e.sqlite_errorname = 13, "SQLITE_FULL"
            raise e
        return self._conn.execute(sql, *args)

    def __getattr__(self, name):
        return getattr(self._conn, name)


def test_store_full_disk_says_the_os_error_not_rollback(campaign, tmp_path, monkeypatch, capsys):
    import shutil

    from bayescal.campaign.store import CampaignStore

    store_path = tmp_path / "toy_campaign.sqlite"
    shutil.copy(campaign / "toy_campaign.sqlite", store_path)
    shutil.copy(campaign / "toy.toml", tmp_path / "toy.toml")
    real_connect = CampaignStore._connect

    def connect(path, read_only=False):
        conn = real_connect(path, read_only)
        return conn if read_only else _FullAtCommit(conn)

    monkeypatch.setattr(CampaignStore, "_connect", staticmethod(connect))
    rc = main(["design", str(tmp_path / "toy.toml"), "--n", "40", "--no-progress", *SIM])
    line = _error_line(capsys)
    assert rc == 2
    assert "cannot rollback" not in line and "no transaction is active" not in line, line
    assert line.startswith(f"bayescal: error: cannot write the campaign store {store_path}:"), line
    assert "SQLITE_FULL" in line and "database or disk is full" in line
    monkeypatch.undo()
    with CampaignStore.open(store_path) as store:  # what was committed is kept, nothing half-added
        assert store.counts()["done"] == 12 and len(store.runs()) == 12


# ---- a real full disk: a 64 KiB tmpfs (root only) ---------------------------------------------------------

@pytest.fixture
def tiny_disk(tmp_path):
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    mnt = tmp_path / f"disk-{uuid.uuid4().hex[:6]}"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def _run(*args, cwd):
    r = subprocess.run([PY, "-m", "bayescal", *args], capture_output=True, text=True, cwd=cwd,
                       env=subprocess_env(NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1"), timeout=300)
    return r.returncode, r.stderr.strip().splitlines()


def test_real_full_disk(campaign, tiny_disk):
    """On a real 64 KiB file system: export --netcdf (a segfault before, exit 139), export --csv of a fuller
    disk, plot and export-sets each end in one line and exit 2, with nothing left behind."""
    rc, err = _run("export", str(campaign / "toy_campaign.sqlite"), "--netcdf", str(tiny_disk / "runs.nc"),
                   cwd=campaign)
    assert rc == 2 and len(err) == 1 and err[0].startswith(f"bayescal: error: cannot write {tiny_disk / 'runs.nc'}: "
                                                           "No space left on device (ENOSPC)"), err
    assert list(tiny_disk.iterdir()) == []
    (tiny_disk / "fill").write_bytes(b"\0" * (62 * 1024))
    rc, err = _run("export", str(campaign / "toy_campaign.sqlite"), "--csv", str(tiny_disk / "runs.csv"), cwd=campaign)
    assert rc == 2 and len(err) == 1 and "cannot write" in err[0] and "ENOSPC" in err[0], err
    (tiny_disk / "fill").unlink()
    rc, err = _run("plot", str(campaign / "posterior.nc"), "--out", str(tiny_disk / "figs"), cwd=campaign)
    assert rc == 2 and "ENOSPC" in err[-1] and not any("Traceback" in e for e in err), err
    (tiny_disk / "fill").write_bytes(b"\0" * (56 * 1024))  # the sets are ~17 kB
    rc, err = _run("-q", "export-sets", str(campaign / "posterior.nc"), "--out", str(tiny_disk / "sets"),
                   cwd=campaign)
    assert rc == 2 and "ENOSPC" in err[-1] and not any("Traceback" in e for e in err), err
    (tiny_disk / "fill").unlink()
    files = [p for p in tiny_disk.rglob("*") if p.is_file()]
    assert files == [], files


def test_real_full_disk_fit_and_design(campaign, tiny_disk):
    """fit printed a 51-line HDF5 traceback and left posterior.nc.tmp; design hid the ENOSPC behind "cannot
    rollback - no transaction is active". On a real 64 KiB file system both say ENOSPC in one line, exit 2."""
    rc, err = _run("-q", "fit", str(campaign / "toy.toml"), "--out", str(tiny_disk / "posterior.nc"), *FIT,
                   cwd=campaign)
    assert rc == 2 and err == [f"bayescal: error: cannot write {tiny_disk / 'posterior.nc'}: No space left on device "
                               "(ENOSPC)"], err
    assert list(tiny_disk.iterdir()) == []
    cfg = tiny_disk / "toy.toml"  # its [design] store lands on the tiny disk
    cfg.write_text((campaign / "toy.toml").read_text())
    rc, err = _run("-q", "design", str(cfg), "--no-progress", *SIM, cwd=tiny_disk)
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith(f"bayescal: error: cannot write the campaign store {tiny_disk / 'toy_campaign.sqlite'}: "
                             "No space left on device (ENOSPC)"), err
    assert "rollback" not in err[0] and "corrupted" not in err[0]
    assert [p.name for p in tiny_disk.iterdir()] == ["toy.toml"]
