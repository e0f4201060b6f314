"""`dem run` interrupted (Ctrl-C, SIGTERM): one line, exit 130, the checkpoint kept for the rerun, no traceback
(issue 29 item 4). The solver is stood in for by a run that saves a checkpoint and is then interrupted, so the
test needs no Numba compilation."""

from __future__ import annotations

import sys
import types
from pathlib import Path

import pytest

from dem.cli import main

TINY = Path(__file__).resolve().parents[1] / "experiments" / "tiny-silo.toml"


@pytest.fixture
def interrupted_solver(monkeypatch):
    """The checkpoint path the run was given (a list, filled by the run)."""
    given = []

    def run_silo(cfg, *, checkpoint=None, **kw):
        if checkpoint is not None:
            checkpoint.write_bytes(b"a checkpoint")  # saved, then Ctrl-C
            given.append(checkpoint)
        raise KeyboardInterrupt

    monkeypatch.setitem(sys.modules, "dem.silo", types.SimpleNamespace(run_silo=run_silo))
    return given


def test_an_interrupted_run_says_one_line_keeps_its_checkpoint_and_exits_130(tmp_path, capsys, interrupted_solver):
    out = tmp_path / "run"
    assert main(["run", str(TINY), "--out", str(out), "--checkpoint-every", "0.01", "-q"]) == 130
    err = capsys.readouterr().err.splitlines()
    [ckpt] = interrupted_solver
    assert ckpt.parent == out
    assert err == [f"dem: interrupted; {ckpt} is kept: rerun the same command to resume from it"]
    assert ckpt.read_bytes() == b"a checkpoint"


def test_an_interrupted_run_without_checkpoints_says_how_to_get_them(tmp_path, capsys, interrupted_solver):
    assert main(["run", str(TINY), "--out", str(tmp_path / "run"), "-q"]) == 130
    assert capsys.readouterr().err.splitlines() == [
        "dem: interrupted (no checkpoint: with --checkpoint-every S a rerun resumes)"]
