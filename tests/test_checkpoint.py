"""Checkpointed silo runs (dem.checkpoint): an interrupted run resumes to the very same numbers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dem import checkpoint, silo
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
    # discharge runs in ~0.05 s chunks): 6 checkpoints in the settle, then 2 in the discharge
    every = 0.01
    ref = silo.run_silo(cfg, threads=1, seed=4, checkpoint=tmp_path / "ref.ckpt", checkpoint_every_s=every)
    assert ref.status == "ok" and not (tmp_path / "ref.ckpt").exists()  # removed once the run is done
    with monkeypatch.context() as m:
        _interrupt_after(m, n_saves)
        with pytest.raises(Interrupt):
            silo.run_silo(cfg, threads=1, seed=4, checkpoint=tmp_path / "run.ckpt", checkpoint_every_s=every)
    assert checkpoint.Checkpointer(tmp_path / "run.ckpt", 1, {}).path.exists()
    import pickle

    assert pickle.loads((tmp_path / "run.ckpt").read_bytes())["phase"] == phase
    res = silo.run_silo(cfg, threads=1, seed=4, checkpoint=tmp_path / "run.ckpt", checkpoint_every_s=every)
    assert res.summary["checkpoint"]["resumed"] == 1
    assert res.rate_kg_s == ref.rate_kg_s  # bit for bit
    np.testing.assert_array_equal(res.mass_in_silo_kg, ref.mass_in_silo_kg)
    assert res.summary["steps"] == ref.summary["steps"]
    assert res.summary["settle"]["bed_top_m"] == ref.summary["settle"]["bed_top_m"]


def test_checkpoint_of_another_run_is_refused(tmp_path, monkeypatch):
    cfg = with_overrides(load_config(TINY), SHORT)
    with monkeypatch.context() as m:
        _interrupt_after(m, 1)
        with pytest.raises(Interrupt):
            silo.run_silo(cfg, threads=1, seed=4, checkpoint=tmp_path / "run.ckpt")
    with pytest.raises(ConfigError, match="another run .*seed"):
        silo.run_silo(cfg, threads=1, seed=5, checkpoint=tmp_path / "run.ckpt")
    (tmp_path / "bad.ckpt").write_bytes(b"not a pickle")
    with pytest.raises(ConfigError, match="unreadable checkpoint"):
        silo.run_silo(cfg, threads=1, seed=4, checkpoint=tmp_path / "bad.ckpt")
