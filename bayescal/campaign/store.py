"""The campaign store: one SQLite file (stdlib ``sqlite3``, WAL journal) holding a whole design campaign.

Tables

``meta``
    ``schema_version``, ``config_hash`` (:meth:`Experiment.config_hash`), ``experiment`` (the resolved
    experiment document as JSON, DEM model inlined, so the store is self-contained), ``simulator``,
    ``created_at``, ``created_by``; ``history`` (one record per design command), ``owner`` (the process
    holding the campaign's lock, while one does).
``points``
    One row per design point: index, unit-cube coordinates, physical parameters.
``runs``
    One row per run (a point and a replicate): ``run_id``, ``point_index``, ``replicate``, ``params`` (JSON),
    ``seed``, ``status`` (``pending`` | ``running`` | ``done`` | ``failed``), ``reason``, ``rate_kg_s``,
    ``rate_stderr_kg_s``, ``times_s`` / ``mass_kg`` (the mass-time series, zlib-compressed little-endian
    float64), ``wall_s``, ``dem_version``, ``package_version``, ``config_hash``, ``summary`` (JSON),
    ``attempts``, ``owner`` (the coordinating process while running), ``started_at`` / ``finished_at``
    (UTC, ISO 8601, written by the worker that ran it), ``host``.

Guarantees

* A run's result is written in a single transaction, once: a trigger refuses any later change to (or
  deletion of) a ``done`` row, so a completed run can never be lost or overwritten.
* ``(point_index, replicate)`` is unique, so extending or resuming never duplicates a run.
* A run left ``running`` by a process that no longer exists (killed, machine rebooted) is put back to
  ``pending`` on the next :meth:`CampaignStore.reset_interrupted`; one owned by a live process makes that
  call fail instead of running it twice.
* One process at a time changes a campaign: :meth:`CampaignStore.lock` records its token in
  ``meta.owner`` (taken over only from a process that no longer exists), and the design commands hold it
  before they add a point or claim a run; a second one is refused with nothing changed.
* Creation is atomic even when several processes create the same store at once: each writes a private
  temporary file and publishes it with a hard link, which fails if the name exists, so one wins and the
  others open the winner's store. (Replacing the file would leave two databases behind one name, sharing
  one ``-wal``, and completed runs written to the loser would vanish.)
* Reading commands open the store read-only (:meth:`CampaignStore.open`), so a campaign in a folder the
  user cannot write can still be fitted, exported and summarised.
"""

from __future__ import annotations

import csv
import json
import os
import secrets
import socket
import sqlite3
import urllib.parse
import zlib
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np

from dem import atomic

from bayescal import __version__
from bayescal.campaign.design import extend_design, replicate_count, replicate_seed
from bayescal.errors import BayescalError, StoreError
from bayescal.experiment.config import Experiment, ExperimentConfigError, experiment_from_dict, load_experiment

SCHEMA_VERSION = "1"
STATUSES = ("pending", "running", "done", "failed")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS points (
    point_index INTEGER PRIMARY KEY,
    unit TEXT NOT NULL,
    params TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS runs (
    run_id INTEGER PRIMARY KEY AUTOINCREMENT,
    point_index INTEGER NOT NULL REFERENCES points(point_index),
    replicate INTEGER NOT NULL,
    params TEXT NOT NULL,
    seed INTEGER NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('pending', 'running', 'done', 'failed')),
    reason TEXT,
    rate_kg_s REAL,
    rate_stderr_kg_s REAL,
    times_s BLOB,
    mass_kg BLOB,
    wall_s REAL,
    dem_version TEXT,
    package_version TEXT,
    config_hash TEXT NOT NULL,
    summary TEXT,
    attempts INTEGER NOT NULL DEFAULT 0,
    owner TEXT,
    started_at TEXT,
    finished_at TEXT,
    host TEXT,
    UNIQUE (point_index, replicate)
);
CREATE TRIGGER IF NOT EXISTS done_runs_are_final BEFORE UPDATE ON runs
    WHEN OLD.status = 'done'
    BEGIN SELECT RAISE(ABORT, 'a done run is final'); END;
CREATE TRIGGER IF NOT EXISTS done_runs_are_kept BEFORE DELETE ON runs
    WHEN OLD.status = 'done'
    BEGIN SELECT RAISE(ABORT, 'a done run is final'); END;
"""


def utc_now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="microseconds")


def encode_series(a: Any) -> bytes | None:
    if a is None:
        return None
    return zlib.compress(np.ascontiguousarray(np.asarray(a, dtype="<f8")).tobytes(), 6)


def decode_series(b: bytes | None) -> np.ndarray:
    if b is None:
        return np.zeros(0)
    return np.frombuffer(zlib.decompress(b), dtype="<f8").copy()


# SQLite's result codes for a failure of the disk under the store, said as the OS error they stand for
_DISK_ERRORS = {"SQLITE_FULL": "No space left on device (ENOSPC)", "SQLITE_IOERR": "Input/output error (EIO)"}


def _db_error(path: Path, e: sqlite3.DatabaseError, what: str) -> StoreError:
    """The one line for an SQLite error: a read-only store said as such (SQLite's SQLITE_READONLY*), a full
    disk or an I/O error as the OS error (SQLITE_FULL, SQLITE_IOERR*: the disk, not the store, is at fault),
    else ``what``."""
    code = getattr(e, "sqlite_errorname", "") or ""
    if code.startswith("SQLITE_READONLY"):
        return StoreError(f"{path}: the campaign store is read-only ({e}); make the file and its folder writable, "
                          f"or work on a copy in a folder you can write")
    disk = next((msg for prefix, msg in _DISK_ERRORS.items() if code.startswith(prefix)), None)
    if disk:
        probe = atomic.disk_error(path.parent)  # the OS's own word: a full disk, a read-only or failing one
        disk = probe.strerror if probe is not None else disk
        return StoreError(f"cannot write the campaign store {path}: {disk} (SQLite {code}: {e}); what was "
                          f"committed is kept: free space or fix the disk, then rerun the same command")
    return StoreError(f"{path}: {what} ({e})")


def _process_token(pid: int | None = None) -> str:
    """host:pid:start-time of a process (start time guards against a recycled pid)."""
    pid = os.getpid() if pid is None else pid
    start = ""
    try:
        import psutil

        start = f"{psutil.Process(pid).create_time():.3f}"
    except Exception:
        pass
    return f"{socket.gethostname()}:{pid}:{start}"


def _owner_alive(owner: str) -> bool:
    try:
        host, pid_s, start = owner.rsplit(":", 2)
        pid = int(pid_s)
    except ValueError:
        return False
    if host != socket.gethostname():
        return False  # cannot tell: treat a foreign owner as gone (a store lives on one machine's disk)
    try:
        import psutil

        if not psutil.pid_exists(pid):
            return False
        if start and f"{psutil.Process(pid).create_time():.3f}" != start:
            return False
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except ImportError:
        try:
            os.kill(pid, 0)
        except OSError:
            return False
        return True
    except Exception:
        return False


def _live_owner_error(path: Path, owner: str) -> StoreError:
    host, pid, _ = owner.rsplit(":", 2)
    return StoreError(f"{path} is being run by another live process (pid {pid} on {host}); wait for it or stop "
                      f"it first (one process runs a store: for more parallel runs, stop it, which keeps every "
                      f"finished run, and start again with --workers N)")


@dataclass
class RunRow:
    run_id: int
    point_index: int
    replicate: int
    params: dict[str, float]
    seed: int
    status: str
    reason: str | None = None
    rate_kg_s: float | None = None
    rate_stderr_kg_s: float | None = None
    wall_s: float | None = None
    dem_version: str | None = None
    package_version: str | None = None
    config_hash: str | None = None
    attempts: int = 0
    started_at: str | None = None
    finished_at: str | None = None
    host: str | None = None


_ROW_FIELDS = ("run_id", "point_index", "replicate", "params", "seed", "status", "reason", "rate_kg_s",
               "rate_stderr_kg_s", "wall_s", "dem_version", "package_version", "config_hash", "attempts",
               "started_at", "finished_at", "host")


class CampaignStore:
    """A campaign store file. Use :meth:`create` (new or matching existing) or :meth:`open` (existing)."""

    def __init__(self, path: Path, conn: sqlite3.Connection, read_only: bool):
        self.path = path
        self.read_only = read_only
        self._conn = conn
        self.owner = _process_token()
        self._lock_depth = 0

    # ---- opening -------------------------------------------------------------------------------------
    @staticmethod
    def _connect(path: Path, read_only: bool = False) -> sqlite3.Connection:
        try:
            if read_only:
                # A WAL reader needs the -shm beside the file. In a folder it cannot write, with no -wal
                # there, no process can be writing the store either, so it is read as an immutable file.
                immutable = not os.access(path.parent, os.W_OK | os.X_OK) and not Path(f"{path}-wal").exists()
                uri = f"file:{urllib.parse.quote(str(path.resolve()))}?mode=ro{'&immutable=1' if immutable else ''}"
                conn = sqlite3.connect(uri, uri=True, timeout=60.0, isolation_level=None)
            else:
                conn = sqlite3.connect(str(path), timeout=60.0, isolation_level=None)
                conn.execute("PRAGMA journal_mode=WAL")
                conn.execute("PRAGMA synchronous=FULL")
            conn.execute("PRAGMA foreign_keys=ON")
            return conn
        except sqlite3.DatabaseError as e:
            raise _db_error(path, e, "not a campaign store or corrupted") from None

    @classmethod
    def open(cls, path: str | Path, read_only: bool = True) -> "CampaignStore":
        """Open an existing store, read-only unless ``read_only=False``; a missing, non-SQLite, corrupted or
        foreign file is a :class:`StoreError`."""
        path = Path(path)
        if not path.exists():
            raise StoreError(f"campaign store not found: {path}")
        if not path.is_file():
            raise StoreError(f"{path}: not a campaign store (not a file)")
        conn = cls._connect(path, read_only)
        store = cls(path, conn, read_only)
        try:
            ok = conn.execute("PRAGMA quick_check").fetchone()[0]
            if ok != "ok":
                raise StoreError(f"{path}: campaign store is corrupted (sqlite quick_check: {ok})")
            tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
            if not {"meta", "points", "runs"} <= tables:
                raise StoreError(f"{path}: not a bayescal campaign store (tables meta/points/runs missing)")
            meta = store.meta()
            for key in ("schema_version", "config_hash", "experiment"):
                if key not in meta:
                    raise StoreError(f"{path}: not a bayescal campaign store (meta.{key} missing)")
            if meta["schema_version"] != SCHEMA_VERSION:
                raise StoreError(f"{path}: campaign schema {meta['schema_version']} is not the supported {SCHEMA_VERSION}")
        except sqlite3.DatabaseError as e:
            conn.close()
            raise _db_error(path, e, "not a campaign store or corrupted") from None
        except StoreError:
            conn.close()
            raise
        return store

    @classmethod
    def create(cls, path: str | Path, experiment: Experiment, simulator: str = "dem") -> "CampaignStore":
        """Create a store for ``experiment``, or open an existing one made from the same config (for writing)."""
        path = Path(path)
        if not path.exists():
            if path.parent and not path.parent.exists():
                raise StoreError(f"{path}: folder {path.parent} does not exist")
            cls._publish_new(path, experiment, simulator)
        store = cls.open(path, read_only=False)
        try:
            store.check_experiment(experiment)
            store.check_simulator(simulator)
        except StoreError:
            store.close()
            raise
        return store

    @classmethod
    def _publish_new(cls, path: Path, experiment: Experiment, simulator: str) -> None:
        """Write a complete new store to a private file and link it to ``path``, unless another process
        published one there first (then theirs is kept: the caller opens and checks it)."""
        tmp = path.with_name(f"{path.name}.creating-{os.getpid()}-{secrets.token_hex(4)}")
        try:
            try:
                conn = sqlite3.connect(str(tmp), timeout=60.0, isolation_level=None)
                try:
                    conn.execute("PRAGMA journal_mode=WAL")
                    conn.execute("PRAGMA synchronous=FULL")
                    conn.executescript(_SCHEMA)
                    conn.execute("BEGIN IMMEDIATE")
                    rows = {"schema_version": SCHEMA_VERSION, "config_hash": experiment.config_hash(),
                            "experiment": json.dumps(experiment.to_dict()), "simulator": simulator,
                            "created_at": utc_now(), "created_by": f"bayescal {__version__}",
                            "experiment_source": experiment.source or ""}
                    conn.executemany("INSERT INTO meta(key, value) VALUES (?, ?)", rows.items())
                    conn.execute("COMMIT")
                    # everything into the file itself: the published name must not depend on this file's -wal
                    conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
                finally:
                    conn.close()
            except sqlite3.DatabaseError as e:  # a new file cannot be corrupted: the disk or folder is at fault
                raise _db_error(path, e, "cannot create the campaign store") from None
            try:
                os.link(tmp, path)  # atomic, and never replaces: the store appears complete or not at all
            except FileExistsError:
                pass  # another process created it at the same moment
            except OSError as e:
                raise StoreError(f"{path}: cannot create the campaign store ({e.strerror}: the folder's file "
                                 f"system must allow hard links)") from None
        finally:
            for suffix in ("", "-wal", "-shm"):
                p = Path(str(tmp) + suffix)
                if p.exists():
                    p.unlink()

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> "CampaignStore":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ---- meta / identity -----------------------------------------------------------------------------
    def _q(self, sql: str, args: Iterable[Any] = ()) -> list[tuple]:
        try:
            return self._conn.execute(sql, tuple(args)).fetchall()
        except sqlite3.DatabaseError as e:
            raise _db_error(self.path, e, "campaign store error") from None

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        """One IMMEDIATE transaction: the write lock is taken at BEGIN, so what it reads holds until COMMIT."""
        if self.read_only:
            raise StoreError(f"{self.path} was opened read-only (CampaignStore.open(..., read_only=False) to "
                             f"change it)")
        try:
            self._conn.execute("BEGIN IMMEDIATE")
            try:
                yield self._conn
                self._conn.execute("COMMIT")
            except BaseException:
                # SQLite has already rolled back after some errors (a full disk at COMMIT, SQLITE_FULL); a
                # ROLLBACK then fails ("no transaction is active") and would hide the error that matters
                if self._conn.in_transaction:
                    try:
                        self._conn.execute("ROLLBACK")
                    except sqlite3.DatabaseError:
                        pass
                raise
        except sqlite3.DatabaseError as e:
            raise _db_error(self.path, e, "campaign store error") from None

    def _tx(self, statements: list[tuple[str, tuple]]) -> list[int]:
        """Run statements in one IMMEDIATE transaction; return their row counts."""
        with self._transaction() as conn:
            return [conn.execute(sql, args).rowcount for sql, args in statements]

    def meta(self) -> dict[str, str]:
        return dict(self._q("SELECT key, value FROM meta"))

    def set_meta(self, key: str, value: str) -> None:
        """Set one free-form meta entry (not the identity keys: schema_version, config_hash, experiment)."""
        if key in ("schema_version", "config_hash", "experiment", "simulator", "owner"):
            raise StoreError(f"meta key {key!r} is fixed when the store is created or kept by lock()")
        self._tx([("INSERT OR REPLACE INTO meta(key, value) VALUES (?, ?)", (key, value))])

    def record_conventions(self, conventions: dict | None) -> None:
        """Record the contact conventions the campaign's simulator computes
        (:func:`bayescal.campaign.conventions.simulator_conventions`) as meta ``contact_conventions``, once: a
        campaign's first record stands (its DEM model, and so its conventions, is fixed by the config hash)."""
        if conventions is None or self.read_only:
            return
        self._tx([("INSERT OR IGNORE INTO meta(key, value) VALUES ('contact_conventions', ?)",
                   (json.dumps(conventions, sort_keys=True),))])

    def conventions(self) -> dict | None:
        """The contact conventions the campaign's runs used: the recorded ones, else (a store made before they
        were recorded) those its simulator and stored DEM model imply; None when unknown."""
        from bayescal.campaign.conventions import conventions_for, from_record

        meta = self.meta()
        recorded = from_record(meta.get("contact_conventions"))
        if recorded is not None:
            return recorded
        return conventions_for(meta.get("simulator", "dem"), self.experiment())

    @property
    def config_hash(self) -> str:
        return self.meta()["config_hash"]

    def experiment(self) -> Experiment:
        """The experiment the store was made from (DEM model inlined)."""
        try:
            doc = json.loads(self.meta()["experiment"])
            return experiment_from_dict(doc, base_dir=None, source=f"{self.path} (stored experiment)")
        except (ValueError, ExperimentConfigError) as e:
            raise StoreError(f"{self.path}: stored experiment config is unreadable ({e})") from None

    def check_experiment(self, experiment: Experiment) -> None:
        mine, theirs = self.config_hash, experiment.config_hash()
        if mine != theirs:
            src = experiment.source or "the given config"
            raise StoreError(
                f"{self.path} was made from a different experiment config than {src} (config hash {mine} != "
                f"{theirs}: the DEM model, parameter fields/box or design seed differ); use another campaign "
                f"path or the original config")

    def check_simulator(self, simulator: str) -> None:
        stored = self.meta().get("simulator", "dem")
        if stored != simulator:
            raise StoreError(f"{self.path} holds runs of simulator {stored!r}, not {simulator!r}; use another campaign path")

    def append_history(self, entry: dict) -> None:
        """Append one provenance record (command, dates, machine, versions, counts) to ``meta.history``."""
        with self._transaction() as conn:  # read and write in one transaction: no concurrent entry is lost
            row = conn.execute("SELECT value FROM meta WHERE key = 'history'").fetchone()
            hist = json.loads(row[0] if row else "[]")
            hist.append(entry)
            conn.execute("INSERT OR REPLACE INTO meta(key, value) VALUES ('history', ?)",
                         (json.dumps(hist, default=str),))

    def history(self) -> list[dict]:
        return json.loads(self.meta().get("history", "[]"))

    # ---- the campaign lock ---------------------------------------------------------------------------
    @contextmanager
    def lock(self) -> Iterator["CampaignStore"]:
        """Hold the campaign for this process while the block runs: no other process may add points or
        claim runs meanwhile. Re-entrant; a holder that no longer exists is taken over. Raises
        :class:`StoreError` (nothing changed) while another live process holds it."""
        if self._lock_depth == 0:
            with self._transaction() as conn:
                row = conn.execute("SELECT value FROM meta WHERE key = 'owner'").fetchone()
                if row and row[0] != self.owner and _owner_alive(row[0]):
                    raise _live_owner_error(self.path, row[0])
                conn.execute("INSERT OR REPLACE INTO meta(key, value) VALUES ('owner', ?)", (self.owner,))
        self._lock_depth += 1
        try:
            yield self
        finally:
            self._lock_depth -= 1
            if self._lock_depth == 0:
                self._tx([("DELETE FROM meta WHERE key = 'owner' AND value = ?", (self.owner,))])

    # ---- design --------------------------------------------------------------------------------------
    def unit_points(self) -> np.ndarray:
        rows = self._q("SELECT unit FROM points ORDER BY point_index")
        if not rows:
            return np.zeros((0, 0))
        return np.array([json.loads(r[0]) for r in rows], dtype=float)

    def ensure_design(self, experiment: Experiment, n: int, replicates: int,
                      replicated_points: int | None) -> dict[str, int]:
        """Make sure points 0..n-1 exist (extending the design if needed) and each has its replicate rows
        (``pending``). Never removes or changes existing points or runs. Returns counts added."""
        self.check_experiment(experiment)
        old = self.unit_points()
        n_old = old.shape[0]
        n_total = max(n, n_old)
        # the Latin hypercube spreads over the parameters without an exact power; those are held (see
        # Experiment.design_unit_points), so no run is spent on what the surrogate carries exactly
        dims = experiment.design_dims
        free = extend_design(old[:, dims] if n_old else np.zeros((0, len(dims))), n_total, experiment.design.seed)
        added = experiment.design_unit_points(free[n_old:])
        unit = np.vstack([old, added]) if n_old else added
        phys = experiment.to_physical(unit)
        stmts: list[tuple[str, tuple]] = []
        for i in range(n_old, n_total):
            params = {name: float(v) for name, v in zip(experiment.names, phys[i])}
            stmts.append(("INSERT INTO points(point_index, unit, params) VALUES (?, ?, ?)",
                          (i, json.dumps([float(u) for u in unit[i]]), json.dumps(params))))
        chash = experiment.config_hash()
        for i in range(n_total):
            params = {name: float(v) for name, v in zip(experiment.names, phys[i])}
            for r in range(replicate_count(i, replicates, replicated_points)):
                stmts.append((
                    "INSERT OR IGNORE INTO runs(point_index, replicate, params, seed, status, config_hash) "
                    "VALUES (?, ?, ?, ?, 'pending', ?)",
                    (i, r, json.dumps(params), replicate_seed(experiment.design.seed, i, r), chash)))
        counts = self._tx(stmts)
        n_new_points = n_total - n_old
        return {"points": n_total, "new_points": n_new_points, "new_runs": int(sum(counts[n_new_points:]))}

    def add_points(self, experiment: Experiment, params: list[dict[str, float]], replicates: int,
                   origin: str, labels: list[str] | None = None) -> list[int]:
        """Append chosen parameter sets (validation picks, refinement points) after the existing points, each
        with ``replicates`` pending runs, in one transaction. ``origin`` (e.g. ``"refine round 1"``) and the
        optional labels are kept in the ``point_origins`` meta entry. Returns the new point indices."""
        self.check_experiment(experiment)
        n_old = self._q("SELECT COUNT(*) FROM points")[0][0]
        chash = experiment.config_hash()
        stmts: list[tuple[str, tuple]] = []
        origins = json.loads(self.meta().get("point_origins", "{}"))
        new = []
        for k, pset in enumerate(params):
            i = n_old + k
            values = {name: float(pset[name]) for name in experiment.names}
            unit = experiment.to_unit(np.array([values[n] for n in experiment.names]))
            if np.any(unit < 0.0) or np.any(unit > 1.0):
                bad = [n for n, u in zip(experiment.names, unit) if not 0.0 <= u <= 1.0]
                raise StoreError(f"point {values} lies outside the parameter box in {', '.join(bad)}")
            stmts.append(("INSERT INTO points(point_index, unit, params) VALUES (?, ?, ?)",
                          (i, json.dumps([float(u) for u in unit]), json.dumps(values))))
            for r in range(max(1, int(replicates))):
                stmts.append(("INSERT INTO runs(point_index, replicate, params, seed, status, config_hash) "
                              "VALUES (?, ?, ?, ?, 'pending', ?)",
                              (i, r, json.dumps(values), replicate_seed(experiment.design.seed, i, r), chash)))
            origins[str(i)] = {"origin": origin, **({"label": labels[k]} if labels else {})}
            new.append(i)
        stmts.append(("INSERT OR REPLACE INTO meta(key, value) VALUES ('point_origins', ?)", (json.dumps(origins),)))
        self._tx(stmts)
        return new

    def point_origins(self) -> dict[int, dict]:
        """point index -> {"origin": ..., "label": ...} for points added by :meth:`add_points` (the others
        are the Latin-hypercube design)."""
        return {int(k): v for k, v in json.loads(self.meta().get("point_origins", "{}")).items()}

    # ---- run life cycle ------------------------------------------------------------------------------
    def reset_interrupted(self) -> int:
        """Put ``running`` rows whose coordinating process is gone back to ``pending``; return how many.
        Raise :class:`StoreError` if a live process (other than this one) is running the campaign."""
        rows = self._q("SELECT DISTINCT owner FROM runs WHERE status = 'running'")
        stale = []
        for (owner,) in rows:
            if owner and owner != self.owner and _owner_alive(owner):
                raise _live_owner_error(self.path, owner)
            stale.append(owner)
        counts = self._tx([("UPDATE runs SET status = 'pending', owner = NULL WHERE status = 'running' AND "
                            "(owner IS ? OR owner = ?)", (o, o)) for o in stale])
        return int(sum(counts))

    def requeue_failed(self) -> int:
        return self._tx([("UPDATE runs SET status = 'pending', reason = NULL WHERE status = 'failed'", ())])[0]

    def pending(self) -> list[RunRow]:
        return self.runs(status="pending")

    def claim(self, run_id: int) -> bool:
        """Mark a pending run as running by this process; False if it was not pending."""
        n = self._tx([("UPDATE runs SET status = 'running', owner = ?, attempts = attempts + 1 "
                       "WHERE run_id = ? AND status = 'pending'", (self.owner, run_id))])[0]
        return n == 1

    def release(self) -> int:
        """Put this process's running rows back to pending (clean interruption)."""
        return self._tx([("UPDATE runs SET status = 'pending', owner = NULL WHERE status = 'running' "
                          "AND owner = ?", (self.owner,))])[0]

    def complete(self, run_id: int, outcome: Any) -> str | None:
        """Write a finished run (``outcome`` is a :class:`bayescal.campaign.runner.RunOutcome`) in one transaction.
        Only a run this process holds as ``running`` is written; returns the status written ('done' or
        'failed'), or None when the row was not this process's to write."""
        status = "done" if outcome.status == "ok" else "failed"
        rate = outcome.rate_kg_s if status == "done" else None
        if status == "done" and (rate is None or not np.isfinite(rate)):
            status, rate = "failed", None
            outcome.reason = outcome.reason or "simulator returned status ok without a finite rate"
        stderr = outcome.rate_stderr_kg_s
        stderr = float(stderr) if stderr is not None and np.isfinite(stderr) else None
        args = (status, outcome.reason or None, rate, stderr if status == "done" else None,
                encode_series(outcome.times_s), encode_series(outcome.mass_kg), outcome.wall_s,
                outcome.dem_version, __version__, json.dumps(outcome.summary or {}, default=str),
                outcome.started_at, outcome.finished_at or utc_now(), outcome.host, run_id, self.owner)
        n = self._tx([(
            "UPDATE runs SET status = ?, reason = ?, rate_kg_s = ?, rate_stderr_kg_s = ?, times_s = ?, "
            "mass_kg = ?, wall_s = ?, dem_version = ?, package_version = ?, summary = ?, started_at = ?, "
            "finished_at = ?, host = ?, owner = NULL WHERE run_id = ? AND status = 'running' AND owner = ?",
            args)])[0]
        return status if n == 1 else None

    # ---- reading -------------------------------------------------------------------------------------
    def runs(self, status: str | None = None) -> list[RunRow]:
        sql = f"SELECT {', '.join(_ROW_FIELDS)} FROM runs"
        args: tuple = ()
        if status is not None:
            sql += " WHERE status = ?"
            args = (status,)
        out = []
        for row in self._q(sql + " ORDER BY run_id", args):
            d = dict(zip(_ROW_FIELDS, row))
            d["params"] = json.loads(d["params"])
            out.append(RunRow(**d))
        return out

    def series(self, run_id: int) -> tuple[np.ndarray, np.ndarray]:
        rows = self._q("SELECT times_s, mass_kg FROM runs WHERE run_id = ?", (run_id,))
        if not rows:
            raise StoreError(f"{self.path}: no run {run_id}")
        return decode_series(rows[0][0]), decode_series(rows[0][1])

    def counts(self) -> dict[str, int]:
        c = {s: 0 for s in STATUSES}
        for s, n in self._q("SELECT status, COUNT(*) FROM runs GROUP BY status"):
            c[s] = n
        return c

    def training_data(self, names: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(X (n, d), y (n,), run_ids) of the done runs, parameters in ``names`` order."""
        done = [r for r in self.runs("done") if r.rate_kg_s is not None and np.isfinite(r.rate_kg_s)]
        X = np.array([[r.params[n] for n in names] for r in done], dtype=float).reshape(len(done), len(names))
        y = np.array([r.rate_kg_s for r in done], dtype=float)
        return X, y, np.array([r.run_id for r in done], dtype=int)

    def status(self) -> dict[str, Any]:
        """The campaign's state as plain data (``bayescal design --status --json``; :meth:`status_text` prints
        it): identity, point and run counts (``running`` only runs whose coordinating process is alive, the
        rest ``interrupted``), the done runs' rates and wall times, the five commonest failure reasons."""
        meta = self.meta()
        c = self.counts()
        # a row whose coordinating process is gone is not running: the next design command redoes it
        interrupted = sum(n for owner, n in self._q("SELECT owner, COUNT(*) FROM runs WHERE status = 'running' "
                                                    "GROUP BY owner") if not (owner and _owner_alive(owner)))
        doc = json.loads(meta["experiment"])
        measured = doc.get("measurement", {})
        out: dict[str, Any] = {
            "campaign": str(self.path), "experiment": doc["experiment"]["name"],
            # what the runs' values (rate_* below) are: the rate in kg/s, or e.g. a heap angle in deg
            "quantity": measured.get("quantity", "rate"), "unit": measured.get("unit", "kg/s"),
            "config_hash": meta["config_hash"], "simulator": meta.get("simulator", "dem"),
            "created_at": meta.get("created_at", "?"), "points": self._q("SELECT COUNT(*) FROM points")[0][0],
            "runs": sum(c.values()), "done": c["done"], "failed": c["failed"], "pending": c["pending"],
            "running": c["running"] - interrupted, "interrupted": interrupted}
        done = self.runs("done")
        if done:
            rates = np.array([r.rate_kg_s for r in done])
            walls = np.array([r.wall_s or 0.0 for r in done])
            out.update(rate_min_kg_s=float(rates.min()), rate_max_kg_s=float(rates.max()),
                       rate_mean_kg_s=float(rates.mean()), wall_total_s=float(walls.sum()),
                       wall_per_run_s=float(walls.mean()), dem_versions=sorted({r.dem_version or "?" for r in done}))
        reasons: dict[str, int] = {}
        for r in self.runs("failed"):
            key = (r.reason or "?").splitlines()[0][:80]
            reasons[key] = reasons.get(key, 0) + 1
        out["failure_reasons"] = [{"reason": k, "runs": v}
                                  for k, v in sorted(reasons.items(), key=lambda kv: -kv[1])[:5]]
        return out

    def status_text(self) -> str:
        st = self.status()
        lines = [f"campaign {st['campaign']}",
                 f"  experiment: {st['experiment']}  (config hash {st['config_hash']}, simulator {st['simulator']}, "
                 f"created {st['created_at']})",
                 f"  points: {st['points']}   runs: {st['runs']}   done: {st['done']}   failed: {st['failed']}   "
                 f"pending: {st['pending']}   running: {st['running']}   interrupted: {st['interrupted']}"]
        if st["done"]:
            lines.append(f"  {st['quantity']}: {st['rate_min_kg_s']:.4g} .. {st['rate_max_kg_s']:.4g} {st['unit']} (mean "
                         f"{st['rate_mean_kg_s']:.4g})   wall: {st['wall_total_s']:.1f} s total, "
                         f"{st['wall_per_run_s']:.2f} s per run   dem versions: {', '.join(st['dem_versions'])}")
        for f in st["failure_reasons"]:
            lines.append(f"  failed x{f['runs']}: {f['reason']}")
        return "\n".join(lines)

    # ---- export --------------------------------------------------------------------------------------
    def export_csv(self, path: str | Path) -> int:
        exp = self.experiment()
        rows = self.runs()
        cols = ["run_id", "point_index", "replicate", *exp.names, "seed", "status", "rate_kg_s",
                "rate_stderr_kg_s", "wall_s", "dem_version", "package_version", "config_hash", "attempts",
                "started_at", "finished_at", "host", "reason"]
        with atomic.atomic_open(path, "w", newline="") as fh:  # whole or not at all
            w = csv.writer(fh)
            w.writerow(cols)
            for r in rows:
                d = r.__dict__ | {n: r.params.get(n) for n in exp.names}
                w.writerow(["" if d.get(c) is None else d.get(c) for c in cols])
        return len(rows)

    def to_dataset(self):
        import xarray as xr

        exp = self.experiment()
        rows = self.runs()
        series = [self.series(r.run_id) for r in rows]
        nmax = max([len(t) for t, _ in series] + [1])
        times = np.full((len(rows), nmax), np.nan)
        mass = np.full((len(rows), nmax), np.nan)
        for i, (t, m) in enumerate(series):
            times[i, : len(t)] = t
            mass[i, : len(m)] = m

        def col(attr: str, dtype: Any = float, fill: Any = np.nan) -> np.ndarray:
            return np.array([fill if getattr(r, attr) is None else getattr(r, attr) for r in rows], dtype=dtype)

        # netCDF attributes cannot be None: a parameter of another simulator than the DEM has no dem_field
        data = {n: ("run", np.array([r.params[n] for r in rows], dtype=float),
                    {"units": p.unit or "1", **({"dem_field": p.dem_field} if p.dem_field else {})})
                for n, p in zip(exp.names, exp.parameters)}
        data.update({
            "point_index": ("run", col("point_index", int, -1)),
            "replicate": ("run", col("replicate", int, -1)),
            "seed": ("run", col("seed", np.int64, -1)),
            "status": ("run", col("status", str, "")),
            "rate_kg_s": ("run", col("rate_kg_s"), {"units": "kg s-1"}),
            "rate_stderr_kg_s": ("run", col("rate_stderr_kg_s"), {"units": "kg s-1"}),
            "wall_s": ("run", col("wall_s"), {"units": "s"}),
            "dem_version": ("run", col("dem_version", str, "")),
            "started_at": ("run", col("started_at", str, "")),
            "finished_at": ("run", col("finished_at", str, "")),
            "times_s": (("run", "sample"), times, {"units": "s"}),
            "mass_kg": (("run", "sample"), mass, {"units": "kg", "long_name": "mass remaining in the silo"}),
        })
        meta = self.meta()
        ds = xr.Dataset(data, coords={"run": col("run_id", int)},
                        attrs={"config_hash": meta["config_hash"], "experiment": meta["experiment"],
                               "simulator": meta.get("simulator", "dem"), "created_at": meta.get("created_at", ""),
                               "exported_by": f"bayescal {__version__}", "exported_at": utc_now()})
        return ds

    def export_netcdf(self, path: str | Path) -> int:
        ds = self.to_dataset()
        write_netcdf(ds, path)
        return ds.sizes["run"]


def write_netcdf(ds: Any, path: str | Path) -> None:
    """Write ``ds`` to ``path`` whole or not at all (:mod:`dem.atomic`). The file is made in memory: HDF5 never
    writes to the disk itself, so a full disk is one line (a :class:`dem.atomic.WriteError`), not an HDF5
    traceback and a crash at the file's second close (issue 29)."""
    import io

    try:
        import h5netcdf  # noqa: F401
    except ImportError:  # pragma: no cover
        data = ds.to_netcdf(engine="scipy")  # netCDF3 bytes
    else:
        buf = io.BytesIO()
        ds.to_netcdf(buf, engine="h5netcdf")
        data = buf.getvalue()
    atomic.write_bytes(path, data)


def open_target(target: str | Path):
    """(store, experiment) from a campaign store or an experiment TOML (which must match its [design] store)."""
    target = Path(target)
    if target.suffix.lower() == ".toml":
        exp = load_experiment(target)
        path = exp.store_path()
        if path is None:
            raise BayescalError(f"{target} names no campaign store ([design] store)")
        if not path.exists():
            raise BayescalError(f"campaign store not found: {path} (the [design] store of {target}); run "
                                f"`bayescal design {target}` first")
        store = CampaignStore.open(path)
        store.check_experiment(exp)
        return store, exp
    store = CampaignStore.open(target)
    return store, store.experiment()
