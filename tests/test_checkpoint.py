"""Checkpointed silo runs (dem.checkpoint): an interrupted run resumes to the very same numbers."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from dem import checkpoint, engine, silo
from dem.config import ConfigError, load_config, with_overrides

TINY = Path(__file__).resolve().parents[1] / "experiments" / "tiny-silo.toml"
# short and recirculating: the re-insertion draws random spots, so resuming must restore the generator too
SHORT = {"settle.time_s": 0.06, "discharge.mode": "recirculating", "discharge.max_time_s": 0.12,
         "discharge.transient_s": 0.03, "discharge.fit_time_s": None, "discharge.record_hz": 400.0}


class Interrupt(Exception):
    pass


def _interrupt_after(monkeypatch, n_saves):
    real = checkpoint.Checkpointer.save
    count = {"n": 0}

    def save(self, *args, **kwargs):
        real(self, *args, **kwargs)
        count["n"] += 1
        if count["n"] == n_saves:
            raise Interrupt  # as if the machine died right after this checkpoint

    monkeypatch.setattr(checkpoint.Checkpointer, "save", save)


@pytest.mark.parametrize("n_saves, phase", [(2, "settle"), (7, "discharge")], ids=["in-settle", "in-discharge"])
def test_interrupted_run_resumes_to_identical_numbers(tmp_path, monkeypatch, n_saves, phase):
    cfg = with_overrides(load_config(TINY), SHORT)
    # every 0.01 simulated seconds, at the ends of the phases' chunks (settle checks every 0.005 s, the
    # discharge runs in chunks of the checkpoint interval): 6 checkpoints in the settle, then 11 in the discharge
    every = 0.01
    ref = silo.run_silo(cfg, threads=1, seed=4, checkpoint=tmp_path / "ref.ckpt", checkpoint_every_s=every)
    assert ref.status == "ok" and not (tmp_path / "ref.ckpt").exists()  # removed once the run is done
    with monkeypatch.context() as m:
        _interrupt_after(m, n_saves)
        with pytest.raises(Interrupt):
            silo.run_silo(cfg, threads=1, seed=4, checkpoint=tmp_path / "run.ckpt", checkpoint_every_s=every)
    assert checkpoint.Checkpointer(tmp_path / "run.ckpt", 1, {}).path.exists()
    blob = checkpoint.read(tmp_path / "run.ckpt")
    assert blob["phase"] == phase
    # only the state is saved: no work arrays, the pair list cut to its pairs
    assert not {"fbuf", "tbuf", "spare_nbr", "spare_hist"} & set(blob["sim"])
    assert len(blob["sim"]["nbr"]) == blob["sim"]["row_start"][-1] < blob["sim"]["list_capacity"]
    res = silo.run_silo(cfg, threads=1, seed=4, checkpoint=tmp_path / "run.ckpt", checkpoint_every_s=every)
    assert res.summary["checkpoint"]["resumed"] == 1
    assert res.rate_kg_s == ref.rate_kg_s  # bit for bit
    np.testing.assert_array_equal(res.mass_in_silo_kg, ref.mass_in_silo_kg)
    assert res.summary["steps"] == ref.summary["steps"]
    assert res.summary["settle"]["bed_top_m"] == ref.summary["settle"]["bed_top_m"]


@pytest.mark.parametrize("every_s", [math.inf, math.nan, 0.0, -0.01])
def test_bad_checkpoint_interval_is_refused_before_compute(tmp_path, monkeypatch, every_s):
    def no_build(*args, **kwargs):
        raise AssertionError("the run was built")

    monkeypatch.setattr(silo, "build_simulation", no_build)
    cfg = with_overrides(load_config(TINY), SHORT)
    with pytest.raises(ConfigError, match="checkpoint_every_s = .*: must be a finite number > 0"):
        silo.run_silo(cfg, threads=1, checkpoint=tmp_path / "run.ckpt", checkpoint_every_s=every_s)
    assert not (tmp_path / "run.ckpt").exists()


def test_checkpoint_of_another_run_is_refused(tmp_path, monkeypatch):
    cfg = with_overrides(load_config(TINY), SHORT)
    with monkeypatch.context() as m:
        _interrupt_after(m, 1)
        with pytest.raises(Interrupt):
            silo.run_silo(cfg, threads=1, seed=4, checkpoint=tmp_path / "run.ckpt")
    with pytest.raises(ConfigError, match="another run .*seed"):
        silo.run_silo(cfg, threads=1, seed=5, checkpoint=tmp_path / "run.ckpt")
    (tmp_path / "bad.ckpt").write_bytes(b"PK\x03\x04 not a zip")
    with pytest.raises(ConfigError, match="unreadable checkpoint"):
        silo.run_silo(cfg, threads=1, seed=4, checkpoint=tmp_path / "bad.ckpt")


def test_checkpoints_keep_their_interval_in_the_discharge(tmp_path, monkeypatch):
    # a 1 mm run takes ~20 min of wall time per 0.05 s of discharge: a checkpoint interval shorter than
    # that must be honoured there too, or a crash loses up to 20 min
    cfg = with_overrides(load_config(TINY), SHORT)
    saves = []
    real = checkpoint.Checkpointer.save

    def save(self, sim, phase, *args, **kwargs):
        saves.append((phase, int(sim.counters[engine.C_STEPS]), self.every_steps))
        real(self, sim, phase, *args, **kwargs)

    monkeypatch.setattr(checkpoint.Checkpointer, "save", save)
    res = silo.run_silo(cfg, threads=1, seed=4, checkpoint=tmp_path / "run.ckpt", checkpoint_every_s=0.01)
    steps = [step for phase, step, _ in saves if phase == "discharge"]
    every = saves[0][2]
    # 0.12 s of discharge at 0.01 s: one checkpoint per interval (the last chunk ends the run instead)
    assert len(steps) >= round(0.12 / 0.01) - 1
    assert max(np.diff(steps)) <= every
    assert res.status == "ok"


def test_run_records_the_dem_version_it_started_with(tmp_path, monkeypatch):
    # a long run must not take the version of a checkout that changed under it while it ran
    versions = iter(["0.1.0+gstart", "0.1.0+glater", "0.1.0+glater"])
    monkeypatch.setattr(silo, "code_version", lambda: next(versions))
    cfg = with_overrides(load_config(TINY), SHORT)
    res = silo.run_silo(cfg, threads=1, seed=4, checkpoint=tmp_path / "run.ckpt", checkpoint_every_s=0.05)
    assert res.summary["dem_version"] == "0.1.0+gstart"


def _interrupted_checkpoint(tmp_path, monkeypatch, cfg, n_saves=3) -> Path:
    with monkeypatch.context() as m:
        _interrupt_after(m, n_saves)
        with pytest.raises(Interrupt):
            silo.run_silo(cfg, threads=1, seed=4, checkpoint=tmp_path / "run.ckpt", checkpoint_every_s=0.01)
    return tmp_path / "run.ckpt"


def test_resume_on_more_threads_only_when_asked_and_recorded(tmp_path, monkeypatch):
    cfg = with_overrides(load_config(TINY), SHORT)
    path = _interrupted_checkpoint(tmp_path, monkeypatch, cfg)
    with pytest.raises(ConfigError, match="threads.*--resume-across-versions"):
        silo.run_silo(cfg, threads=2, seed=4, checkpoint=path, checkpoint_every_s=0.01)
    assert path.exists()  # the refused checkpoint is kept
    res = silo.run_silo(cfg, threads=2, seed=4, checkpoint=path, checkpoint_every_s=0.01,
                        resume_across_versions=True)
    assert res.status == "ok" and res.summary["threads"] == 2
    (segment,) = res.summary["checkpoint"]["lineage"]
    assert segment["threads"] == 1 and segment["until_step"] > 0
    with pytest.raises(ConfigError, match="another run .*seed"):  # the physics must still match
        silo.run_silo(cfg, threads=1, seed=5, checkpoint=_interrupted_checkpoint(tmp_path, monkeypatch, cfg),
                      checkpoint_every_s=0.01, resume_across_versions=True)


def test_a_folder_given_as_the_checkpoint_holds_checkpoint_npz(tmp_path, monkeypatch):
    """run_silo(checkpoint=FOLDER) keeps its checkpoint as FOLDER/checkpoint.npz (as `dem run` does), where it
    raised IsADirectoryError; the interrupted run resumes from it."""
    cfg = with_overrides(load_config(TINY), SHORT)
    folder = tmp_path / "run"
    folder.mkdir()
    with monkeypatch.context() as m:
        _interrupt_after(m, 2)
        with pytest.raises(Interrupt):
            silo.run_silo(cfg, threads=1, seed=4, checkpoint=folder, checkpoint_every_s=0.01)
    assert (folder / checkpoint.FILE_NAME).exists()
    res = silo.run_silo(cfg, threads=1, seed=4, checkpoint=folder, checkpoint_every_s=0.01)
    assert res.status == "ok" and res.summary["checkpoint"]["resumed"] == 1
