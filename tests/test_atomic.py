"""dem.atomic, the one home of atomic writing, and the dem writers on it (summary.json, the mass-time CSV, VTK
frames, the .pvd, checkpoints): whole or not at all, a failed write one WriteError naming the file and the
cause, no temporary file left (issue 29 item 3)."""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

import numpy as np
import pytest

from dem import atomic
from dem.atomic import WriteError


def _fail_fsync(monkeypatch, code=errno.ENOSPC):
    def fsync(fd):
        raise OSError(code, os.strerror(code))

    monkeypatch.setattr(os, "fsync", fsync)


def _temps(folder):
    return [p.name for p in folder.iterdir() if p.name.endswith(".tmp")]


def test_write_text_whole_and_mode_follows_umask(tmp_path):
    old = os.umask(0o027)
    try:
        p = atomic.write_text(tmp_path / "a.json", "{}\n")
    finally:
        os.umask(old)
    assert p.read_text() == "{}\n" and stat.S_IMODE(p.stat().st_mode) == 0o640 and _temps(tmp_path) == []
    p.chmod(0o600)
    atomic.write_text(p, "[]\n")  # a replaced file keeps its mode
    assert stat.S_IMODE(p.stat().st_mode) == 0o600 and p.read_text() == "[]\n"


@pytest.mark.parametrize("code, name", [(errno.ENOSPC, "ENOSPC"), (errno.EIO, "EIO"), (errno.EROFS, "EROFS")])
def test_failure_is_one_line_and_leaves_nothing(tmp_path, monkeypatch, code, name):
    old = tmp_path / "old.csv"
    old.write_text("previous\n")
    _fail_fsync(monkeypatch, code)
    for path in (tmp_path / "new.csv", old):
        with pytest.raises(WriteError) as e:
            atomic.write_text(path, "x" * 10000)
        assert str(e.value) == f"cannot write {path}: {os.strerror(code)} ({name})"
        assert e.value.errno == code and e.value.filename == str(path)
    assert not (tmp_path / "new.csv").exists() and old.read_text() == "previous\n"
    assert _temps(tmp_path) == []


def test_library_errors_read_for_their_errno(tmp_path):
    """HDF5 says an OS failure in its own words; anything that is not an OS failure passes unchanged."""
    with pytest.raises(WriteError, match=r"No space left on device \(ENOSPC\)"):
        with atomic.atomic_path(tmp_path / "p.nc"):
            raise RuntimeError("Can't close file (file write failed: errno = 28, error message = 'No space left')")
    with pytest.raises(ValueError, match="a bug"):
        with atomic.atomic_path(tmp_path / "q.nc") as tmp:
            tmp.write_bytes(b"half")
            raise ValueError("a bug")
    assert list(tmp_path.iterdir()) == []


def test_write_files_all_or_none(tmp_path, monkeypatch):
    real, calls = os.replace, []

    def replace(src, dst):
        calls.append(dst)
        raise OSError(errno.EIO, os.strerror(errno.EIO))

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(WriteError, match=r"a\.nc: Input/output error \(EIO\)"):
        atomic.write_files({tmp_path / "a.nc": b"1", tmp_path / "a.surrogate.json": "{}"})
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setattr(os, "replace", real)
    assert atomic.write_files({tmp_path / "a.nc": b"1", tmp_path / "b.json": "{}"})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.nc", "b.json"]


def test_dem_writers(tmp_path, monkeypatch):
    from dem import checkpoint
    from dem.output import VtkSeriesWriter, write_mass_time_csv, write_summary_json

    _fail_fsync(monkeypatch)
    with pytest.raises(WriteError, match=r"summary\.json: No space left on device \(ENOSPC\)"):
        write_summary_json(tmp_path / "summary.json", {"a": 1})
    with pytest.raises(WriteError, match=r"mass_time\.csv: No space"):
        write_mass_time_csv(tmp_path / "mass_time.csv", [0.0], [1.0], [0.0])
    w = VtkSeriesWriter(tmp_path / "vtk")
    with pytest.raises(WriteError, match=r"particles_000000001\.vtu: No space"):
        w.write(1, 0.0, np.zeros((2, 3)), np.zeros((2, 3)), np.ones(2), np.arange(2))
    with pytest.raises(WriteError, match=r"particles\.pvd: No space"):
        w.close()
    with pytest.raises(WriteError, match=r"checkpoint\.npz: No space"):
        checkpoint.write(tmp_path / "checkpoint.npz", {"x": np.zeros(3)})
    left = [p.name for p in tmp_path.rglob("*") if p.is_file()]
    assert left == [], left


def test_dem_run_says_one_line(tmp_path, monkeypatch, capsys):
    """`dem run` whose outputs cannot be written: one line naming the file, exit 2 (the run itself stubbed)."""
    import dem.silo
    from dem.cli import main

    def run_silo(cfg, out_dir, **kw):
        raise atomic.write_error(OSError(errno.ENOSPC, "x"), out_dir / "summary.json")

    monkeypatch.setattr(dem.silo, "run_silo", run_silo)
    cfg = Path(__file__).resolve().parents[1] / "experiments" / "tiny-silo.toml"
    rc = main(["run", str(cfg), "--out", str(tmp_path / "run"), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err == [f"dem: error: cannot write {tmp_path / 'run' / 'summary.json'}: No space left on "
                               f"device (ENOSPC)"], err
