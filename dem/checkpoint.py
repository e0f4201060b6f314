"""Checkpoints of a silo run, so an hours-long run survives a crash or the end of a session.

A checkpoint is one `.npz` file (`FILE_NAME` in a run's folder), written to a temporary name in the same
folder and `os.replace`d, so it is whole or absent. It holds the `Simulation`'s state (arrays and counters,
not its work arrays), the phase the run is in with that phase's loop state, and the run's identity (config
and its SHA-256, seed, thread count, DEM version). Its member `header` is UTF-8 JSON: the format, the
identity, and the state with every array replaced by a reference to its own member; the arrays are plain
numeric `.npy` members read with `allow_pickle=False`. Nothing in the file can execute on load (see
docs/trust.md), and the identity is checked from the header before any array is read.
Earlier DEM versions wrote pickles (`OLD_FILE_NAME`); they are never read, only named in the refusal.

`run_silo(..., checkpoint=path)` writes one every `every_steps` steps and, when it finds a matching file at
start, continues from it; a file of another run is refused with a message rather than silently used or
overwritten. `Checkpointer` reads and writes the file; `RunCheckpoint` is a run's side of it (resuming,
the saves between the phases' chunks, the lineage, the summary's checkpoint entry).

Determinism: the compiled loop draws re-insertion spots from Numba's own generator, whose state cannot be
saved, so at every checkpoint step the generator is reseeded from (seed, step) whether or not the run
was interrupted there. A checkpointed run therefore gives the same numbers however often it is stopped
and resumed (at the same thread count); it differs, at the level of run-to-run scatter, from the same
run without checkpoints.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from dem import atomic, engine
from dem.config import ConfigError, SiloConfig, config_to_dict

FORMAT = 3  # 3: npz arrays + JSON header (1 and 2 were pickles, never read: they could run code)
FILE_NAME = "checkpoint.npz"  # in a run's output folder
OLD_FILE_NAME = "checkpoint.pkl"  # what DEM versions up to format 2 wrote there
HEADER = "header"  # the npz member holding the JSON header
_ZIP_MAGIC = b"PK\x03\x04"
# identity fields a run may be continued across on request: the physics (config, seed) stays the same
RESUMABLE_CHANGES = ("threads", "dem_version")


class CheckpointError(ValueError):
    """A checkpoint file exists but belongs to another run (or is unreadable); the message says what to do."""


def old_format_refusal(folder: str | Path) -> str | None:
    """The one-line refusal for an old-format (pickle) checkpoint in `folder`, None when there is none. The
    file is never opened: unpickling runs whatever code its author put in it."""
    old = Path(folder) / OLD_FILE_NAME
    if not old.exists():
        return None
    return (f"{old}: an old-format (pickle) checkpoint of an earlier DEM version, which is not read (loading "
            f"a pickle can run code); move it away to start the run afresh")


def config_sha256(config: dict) -> str:
    """SHA-256 of a config's canonical JSON (sorted keys): the config's identity in one header field."""
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()


def write(path: str | Path, blob: dict) -> None:
    """Write `blob` (nested dicts / lists of JSON values and NumPy arrays, numeric dtypes only) as a
    checkpoint: a temporary file in the same folder, fsync'd, then renamed over `path`."""
    arrays: dict[str, np.ndarray] = {}

    def encode(value: Any, where: str) -> Any:
        if isinstance(value, dict):
            return {str(k): encode(v, f"{where}.{k}") for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [encode(v, f"{where}.{i}") for i, v in enumerate(value)]
        if isinstance(value, np.ndarray):
            if value.dtype.kind not in "biuf":
                raise TypeError(f"checkpoint {where}: array of dtype {value.dtype} (numeric only)")
            arrays[where] = value
            return {"__array__": where}
        if isinstance(value, np.generic):
            return value.item()
        return value

    header = json.dumps(encode(blob, "state"), allow_nan=True).encode()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic.atomic_open(path, "wb") as fh:  # whole or absent; a failed write is a dem.atomic.WriteError
        np.savez(fh, **{HEADER: np.frombuffer(header, dtype=np.uint8)}, **arrays)


def read(path: str | Path, check: Callable[[dict], None] | None = None) -> dict:
    """The blob `write` saved at `path`. `check(blob_without_arrays)` runs on the header alone, before any
    array is read (the identity check; it raises to refuse). CheckpointError when the file is not a
    checkpoint of this format; nothing in the file is executed (no pickle: `allow_pickle=False`)."""
    path = Path(path)
    with open(path, "rb") as fh:
        magic = fh.read(len(_ZIP_MAGIC))
    if magic != _ZIP_MAGIC:
        raise CheckpointError(f"{path}: not a checkpoint of this DEM version (an .npz file; a pickle is never "
                              f"read, it could run code); move it away to start the run afresh")
    try:
        with np.load(path, allow_pickle=False) as npz:
            header = npz[HEADER]
            if header.dtype != np.uint8 or header.ndim != 1:
                raise ValueError(f"member {HEADER!r} is not UTF-8 bytes")
            blob = json.loads(header.tobytes().decode())
            if not isinstance(blob, dict) or blob.get("format") != FORMAT:
                raise CheckpointError(f"{path}: not a checkpoint of this DEM version (format "
                                      f"{blob.get('format') if isinstance(blob, dict) else '?'}, this DEM "
                                      f"reads {FORMAT}); move it away to start afresh")
            if check is not None:
                check(blob)
            return _decode(blob, npz)
    except CheckpointError:
        raise
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
        raise CheckpointError(f"{path}: unreadable checkpoint ({type(exc).__name__}: {exc}); move it "
                              f"away to start the run afresh") from None


def _decode(value: Any, npz: Any) -> Any:
    """The header's value with each {"__array__": name} replaced by that member of `npz`."""
    if isinstance(value, dict):
        if set(value) == {"__array__"}:
            return npz[value["__array__"]]
        return {k: _decode(v, npz) for k, v in value.items()}
    if isinstance(value, list):
        return [_decode(v, npz) for v in value]
    return value


def _as_json(value: Any) -> Any:
    """`value` as it comes back from a header (tuples as lists, NumPy scalars as Python numbers)."""
    return json.loads(json.dumps(value, default=lambda v: v.item()))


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
        blob = {"format": FORMAT, "identity": self.identity,
                "config_sha256": config_sha256(_as_json(self.identity.get("config"))), "phase": phase,
                "sim": sim.state(), "phase_state": phase_state, "run_state": run_state}
        write(self.path, blob)
        self.written += 1

    def load(self, accept_changed: tuple[str, ...] = ()) -> dict | None:
        """The saved state of this run, None if there is no checkpoint; CheckpointError if it is another's
        (checked from the header, before its arrays are read) or an old-format pickle (never opened).

        accept_changed: identity fields allowed to differ (RESUMABLE_CHANGES: continue a run on more
        threads or after a DEM fix); the run then goes on with the same physics but is no longer
        bit-reproducible from scratch, which the caller records."""
        old = old_format_refusal(self.path.parent)
        if old is not None:
            raise CheckpointError(old)
        if not self.path.exists():
            return None
        mine = _as_json(self.identity)

        def check(blob: dict) -> None:
            theirs = blob.get("identity") or {}
            diff = sorted(k for k in set(theirs) | set(mine) if theirs.get(k) != mine.get(k))
            refused = [k for k in diff if k not in accept_changed]
            if refused:
                hint = (" (a thread count or DEM version alone may be continued with --resume-across-versions)"
                        if set(refused) <= set(RESUMABLE_CHANGES) else "")
                raise CheckpointError(f"{self.path} is a checkpoint of another run (differs in: "
                                      f"{', '.join(refused)}); use another output folder, or move it away to "
                                      f"start afresh{hint}")

        return read(self.path, check)

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)


def restore(sim: Any, saved: dict) -> None:
    """Put a checkpoint's arrays and counters into a freshly built Simulation of the same run."""
    sim.load_state(saved["sim"])


def new_run_state() -> dict:
    """What a run carries across its sessions besides the Simulation, saved with every checkpoint: the wall
    time of the earlier sessions, the settle phase's info and performance once it is over, the VTK frames
    written, how often it was resumed, and (after a resumption across versions) its `lineage`."""
    return {"wall_before_s": 0.0, "settle_info": None, "settle_perf": None, "vtk_frames": [], "resumed": 0}


class RunCheckpoint:
    """The checkpoints of one silo run (`dem.silo.run_silo`): the saved run it continues, and the saves its
    phases make every `every_s` seconds of simulated time.

    Opening one reads the file: CheckpointError if it belongs to another run (unless only fields in
    `accept_changed` differ). `resume(sim)` then puts the saved state into the freshly built Simulation.
    """

    def __init__(self, path: str | Path, every_s: float, dt_s: float, identity: dict, seed: int,
                 accept_changed: tuple[str, ...] = ()):
        self.every_s = float(every_s)
        self.file = Checkpointer(path, max(1, round(every_s / dt_s)), identity)
        self.seed = int(seed)
        self.saved = self.file.load(accept_changed)
        self.run_state = new_run_state() if self.saved is None else self.saved["run_state"]

    @classmethod
    def open(cls, path: str | Path, every_s: float, sim: Any, cfg: SiloConfig, *, seed: int, version: str,
             resume_across_versions: bool = False) -> RunCheckpoint:
        """The checkpoints of the run of `cfg` and `seed` that DEM `version` has built in `sim`, continuing the
        saved run in `sim` when the file holds one; ConfigError (before any compute) when it is another run's.
        `path`: the checkpoint file, or an existing folder to hold it as FILE_NAME (as `dem run` keeps it)."""
        if Path(path).is_dir():
            path = Path(path) / FILE_NAME
        identity = {"config": config_to_dict(cfg), "seed": seed, "threads": sim.threads, "dem_version": version}
        try:
            ckpt = cls(path, every_s, sim.dt_s, identity, seed, RESUMABLE_CHANGES if resume_across_versions else ())
        except CheckpointError as exc:
            raise ConfigError(str(exc)) from None
        ckpt.resume(sim)
        return ckpt

    @property
    def resumed_phase(self) -> str | None:
        """The phase the saved run stopped in ("settle", "discharge"); None when the run starts afresh."""
        return None if self.saved is None else self.saved["phase"]

    def phase_state(self, phase: str) -> dict | None:
        """The loop state of `phase` to continue from, if the saved run stopped in that phase."""
        return self.saved["phase_state"] if self.resumed_phase == phase else None

    def resume(self, sim: Any) -> None:
        """Continue the saved run (if any) in `sim`: restore its state, count the resumption, add the earlier
        segment to the lineage when the thread count or DEM version changed, reseed the generator."""
        if self.saved is None:
            return
        restore(sim, self.saved)
        state = self.run_state
        state["resumed"] += 1
        theirs = self.saved["identity"]
        step = int(sim.counters[engine.C_STEPS])
        if any(theirs[k] != self.file.identity[k] for k in RESUMABLE_CHANGES):
            lineage = state.setdefault("lineage", [])
            lineage.append({"dem_version": theirs["dem_version"], "threads": theirs["threads"], "until_step": step,
                            "wall_s": state["wall_before_s"] - sum(x["wall_s"] for x in lineage)})
        reseed(self.seed, step)

    def on_chunk(self, sim: Any, phase: str, wall_s: Callable[[], float], vtk: Any = None) -> Callable[[dict], None]:
        """The `on_chunk(state)` callback of a phase: saves a checkpoint when an interval boundary has passed
        since the last call, with the run's wall time so far (`wall_s()`) and the VTK writer's frames."""
        last = [int(sim.counters[engine.C_STEPS])]

        def on_chunk(phase_state: dict) -> None:
            step = int(sim.counters[engine.C_STEPS])
            if self.file.due(step, last[0]):
                reseed(self.seed, step)  # at every checkpoint step, resumed or not: same numbers either way
                self.run_state["wall_before_s"] = wall_s()
                self.run_state["vtk_frames"] = vtk.frames if vtk is not None else []
                self.file.save(sim, phase, phase_state, self.run_state)
            last[0] = step

        return on_chunk

    def summary(self) -> dict:
        """The run summary's `checkpoint` entry."""
        return {"every_steps": self.file.every_steps, "resumed": self.run_state["resumed"],
                "written_this_session": self.file.written, "lineage": self.run_state.get("lineage", [])}

    def remove(self) -> None:
        """The run is complete (its outputs are final): the file goes."""
        self.file.remove()
