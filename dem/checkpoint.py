"""Checkpoints of a silo run, so an hours-long run survives a crash or the end of a session.

A checkpoint is one pickle file (written to a temporary name and `os.replace`d, so it is whole or absent)
holding the `Simulation`'s state (arrays and counters, not its work arrays), the phase the run is in with
that phase's loop state, and the run's identity (config, seed, thread count, DEM version).
`run_silo(..., checkpoint=path)` writes one every `every_steps` steps and, when it finds a matching file at
start, continues from it; a file of another run is refused with a message rather than silently used or
overwritten.

Determinism: the compiled loop draws re-insertion spots from Numba's own generator, whose state cannot be
saved, so at every checkpoint step the generator is reseeded from (seed, step) whether or not the run
was interrupted there. A checkpointed run therefore gives the same numbers however often it is stopped
and resumed (at the same thread count); it differs, at the level of run-to-run scatter, from the same
run without checkpoints.
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import Any

import numpy as np

from dem import engine

FORMAT = 2  # 2: the Simulation's state() without its work arrays
# identity fields a run may be continued across on request: the physics (config, seed) stays the same
RESUMABLE_CHANGES = ("threads", "dem_version")


class CheckpointError(ValueError):
    """A checkpoint file exists but belongs to another run (or is unreadable); the message says what to do."""


def reseed(seed: int, step: int) -> None:
    """Reseed the compiled loop's generator from (seed, step)."""
    ss = np.random.SeedSequence([int(seed), int(step)])
    engine.seed_rng(int(ss.generate_state(1, dtype=np.uint32)[0]))


class Checkpointer:
    """Writes the checkpoints of one run; `due` tells the phases when (every `every_steps` steps)."""

    def __init__(self, path: str | Path, every_steps: int, identity: dict):
        if every_steps < 1:
            raise ValueError(f"checkpoint interval must be >= 1 step, got {every_steps}")
        self.path = Path(path)
        self.every_steps = int(every_steps)
        self.identity = identity
        self.written = 0

    def due(self, step: int, last_step: int) -> bool:
        """Whether a checkpoint boundary lies in (last_step, step]."""
        return step // self.every_steps > last_step // self.every_steps

    def save(self, sim: Any, phase: str, phase_state: dict, run_state: dict) -> None:
        blob = {"format": FORMAT, "identity": self.identity, "sim": sim.state(), "phase": phase,
                "phase_state": phase_state, "run_state": run_state}
        tmp = self.path.with_name(self.path.name + f".tmp-{os.getpid()}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as fh:
            pickle.dump(blob, fh, protocol=pickle.HIGHEST_PROTOCOL)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.path)
        self.written += 1

    def load(self, accept_changed: tuple[str, ...] = ()) -> dict | None:
        """The saved state of this run, None if there is no checkpoint; CheckpointError if it is another's.

        accept_changed: identity fields allowed to differ (RESUMABLE_CHANGES: continue a run on more
        threads or after a DEM fix); the run then goes on with the same physics but is no longer
        bit-reproducible from scratch, which the caller records."""
        if not self.path.exists():
            return None
        try:
            with open(self.path, "rb") as fh:
                blob = pickle.load(fh)
        except Exception as exc:
            raise CheckpointError(f"{self.path}: unreadable checkpoint ({type(exc).__name__}: {exc}); move it "
                                  f"away to start the run afresh") from None
        if isinstance(blob, dict) and blob.get("format") == 1:
            blob = _upgrade_format_1(blob)
        if not isinstance(blob, dict) or blob.get("format") != FORMAT:
            raise CheckpointError(f"{self.path}: not a checkpoint of this DEM version; move it away to start afresh")
        theirs = blob["identity"]
        diff = sorted(k for k in set(theirs) | set(self.identity) if theirs.get(k) != self.identity.get(k))
        refused = [k for k in diff if k not in accept_changed]
        if refused:
            hint = (" (a thread count or DEM version alone may be continued with --resume-across-versions)"
                    if set(refused) <= set(RESUMABLE_CHANGES) else "")
            raise CheckpointError(f"{self.path} is a checkpoint of another run (differs in: {', '.join(refused)}); "
                                  f"use another output folder, or move it away to start afresh{hint}")
        return blob

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)


def _upgrade_format_1(blob: dict) -> dict:
    """Format 1 (DEM 0.1.0 up to commit 35c3cbc) saved the Simulation's whole __dict__, work arrays included,
    and 9 counters (no C_PENDING_SINCE: that code re-inserted spheres at once, so any still waiting count
    their wait from the checkpoint's step)."""
    from dem.simulation import Simulation

    sim = {k: v for k, v in blob["sim"].items() if k not in Simulation.NOT_STATE}
    sim["list_capacity"] = int(sim["nbr"].shape[0])
    old = sim["counters"]
    counters = np.zeros(engine.N_COUNTERS)
    counters[: old.shape[0]] = old
    counters[engine.C_PENDING_SINCE] = old[engine.C_STEPS]
    sim["counters"] = counters
    return dict(blob, sim=sim, format=FORMAT)


def restore(sim: Any, saved: dict) -> None:
    """Put a checkpoint's arrays and counters into a freshly built Simulation of the same run."""
    sim.load_state(saved["sim"])
