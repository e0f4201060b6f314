"""Running a campaign's pending runs: the simulator protocol, the DEM simulator, local and Dask execution.

Simulator protocol (docs/simulators.md)
    A simulator is a picklable callable ``sim(params: dict[str, float], seed: int, threads: int = 1) ->
    RunOutcome`` (``threads`` may be left out of its signature). ``params`` maps the experiment's parameter
    names to values; ``seed`` is the run's seed (each replicate has its own); ``threads`` the cores the run may
    use. It returns a :class:`RunOutcome`: the rate, its standard error, the mass-time series and any other
    observables in ``summary``; for an experiment whose ``[measurement] quantity`` is not the rate (e.g. the
    heap angle) ``rate_kg_s`` / ``rate_stderr_kg_s`` carry the run's value of that quantity and its standard
    error, in the measurement's unit (the store's rate columns hold whatever the experiment measures). An
    optional ``check()`` method is called once before any run and raises a one-line :class:`SimulatorError`
    for what would make every run fail (a missing binary, a bad option).
    :func:`resolve_simulator` turns a name into a simulator: ``"package.module:name"``, or a name registered in
    the entry-point group ``bayescal.simulators`` (:data:`ENTRY_POINT_GROUP`; this package registers ``dem``,
    :class:`DemSimulator`, ``command`` and ``liggghts``, see ``pyproject.toml``); a class found either way is
    instantiated with the experiment, whose ``simulator`` table carries the plug-in's ``options``.
    :mod:`bayescal.testing` has cheap analytic simulators for tests and what-if studies.

Execution
    :func:`run_campaign` holds the campaign's lock (:meth:`CampaignStore.lock`), resets runs left
    ``running`` by a dead process, then runs every ``pending`` run:
    in this process when one worker is enough, in a ``ProcessPoolExecutor`` (spawned workers) otherwise,
    or on an existing Dask distributed cluster when a scheduler address (or a ``Client``) is given. It keeps
    only as many runs in flight as there are workers, so ``running`` rows are runs actually executing, and
    writes each result to the store as soon as it arrives. Workers x threads per run never exceed the
    machine's cores; on Dask, threads per run never exceed a worker's cores, and when the workers declare a
    ``cores`` resource (``dask worker --resources "cores=C"``) every run is submitted with
    ``resources={"cores": threads_per_run}``, so the Dask scheduler never starts more runs on a worker than its
    cores hold (Dask's abstract worker resources: https://distributed.dask.org/en/stable/resources.html); more
    than one thread per run needs that declaration (``docs/cluster.md``). A lost Dask scheduler ends the
    campaign with :class:`SchedulerLostError` (runs in flight back to pending, done runs kept); a lost Dask
    worker's runs are rerun by the scheduler on the others. A tqdm bar shows runs done, failed and the ETA.
    Progress lines go to ``log`` (default: this module's :mod:`logging` logger, INFO), each finished run to
    that logger at DEBUG.
"""

from __future__ import annotations

import hashlib
import importlib
import itertools
import json
import inspect
import logging
import os
import signal
import socket
import sys
import threading
import time
import traceback
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from bayescal.errors import BayescalError, SchedulerLostError, SimulatorError
from bayescal.experiment.spec import Experiment
from bayescal.campaign.store import CampaignStore, utc_now

LOGGER = logging.getLogger(__name__)
ENTRY_POINT_GROUP = "bayescal.simulators"  # where plug-in packages register simulators by name
CORES_RESOURCE = "cores"  # the Dask worker resource a run's threads are counted against
WORKER_WAIT_S = 60.0  # how long a campaign waits for the first Dask worker to join the scheduler
SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss")  # Dask's TCP-based comms: an address is HOST:PORT behind one
SCHEDULER_PROBE_S = 5.0  # how long the check before anything is created tries to reach the scheduler
PARENT_POLL_S = 0.2  # how often a pool worker looks whether the process that started it is still there
WORKER_STOP_S = 10.0  # how long an interruption waits for the pool workers to end their runs' processes


@dataclass
class RunOutcome:
    """What one simulator run returns (the record the campaign store keeps). A simulator fills the fields up
    to ``summary``; :func:`execute_run` adds the timing and the host."""

    status: str  # "ok" | "failed"
    rate_kg_s: float | None = None  # the discharge rate; required (finite) with "ok"
    rate_stderr_kg_s: float | None = None  # its standard error, e.g. of the least-squares slope
    times_s: np.ndarray | None = None  # the mass-time series: time since the outlet opened
    mass_kg: np.ndarray | None = None  # ... and the mass above the outlet (or discharged) at those times
    wall_s: float | None = None
    reason: str | None = None  # one line: why a run failed
    dem_version: str | None = None  # the simulator and its version, e.g. "LIGGGHTS-PUBLIC 3.8.0"
    summary: dict = field(default_factory=dict)  # any other observables and provenance, JSON-able: what an
    #   [observables.NAME] source = "summary:DOTTED.KEY" reads
    started_at: str | None = None
    finished_at: str | None = None
    host: str | None = None


class Simulator(Protocol):
    def __call__(self, params: dict[str, float], seed: int, threads: int = 1) -> RunOutcome: ...


class DemSimulator:
    """Runs the project's DEM on the experiment's DEM model with a parameter set applied through
    :meth:`Experiment.dem_overrides`: the silo (``dem.silo.run_silo``: its rate, standard error and mass-time
    series), or for a DEM model with a ``[heap]`` table the heap test (``dem.heap.run_heap``), whose run
    records the experiment's measured quantity (``[measurement] quantity``, e.g. ``"heap_angle"``, read from
    the run's summary by :mod:`bayescal.experiment.observables`) and the angle's standard error as its value,
    and the heap's summary. ``dem`` is imported only when a run starts."""

    name = "dem"

    def __init__(self, experiment: Experiment):
        if experiment.dem_model is None:
            raise SimulatorError("the experiment has no DEM model: set [dem] config (and/or [dem.overrides])")
        self.experiment = experiment
        self._base = None

    def __getstate__(self) -> dict:
        return {"experiment": self.experiment, "_base": None}

    def _config(self, params: dict[str, float]):
        from dem.config import config_from_dict, with_overrides

        if self._base is None:
            self._base = config_from_dict(self.experiment.dem_model)
        return with_overrides(self._base, self.experiment.dem_overrides(params))

    def check(self) -> None:
        """Validate the DEM model at every corner of the box before any run (one-line error otherwise): the
        stability limit of the time step falls with density and rises with stiffness, so the worst case can
        be any corner."""
        try:
            from dem.config import ConfigError
        except ImportError as e:
            raise SimulatorError(f"cannot import the DEM package: {e}") from None
        exp = self.experiment
        try:
            for corner in itertools.product(*zip(exp.lows, exp.highs)):
                self._config(dict(zip(exp.names, corner)))
        except ConfigError as e:
            raise SimulatorError(f"DEM model rejected by dem.config: {e}") from None
        if exp.dem_checkpoint_every_s is not None:
            folder = exp.checkpoint_dir()
            if folder is None:
                raise SimulatorError("[dem] checkpoint_every_s: no folder for the checkpoints (the experiment has no "
                                     "design store to put them beside): set [dem] checkpoint_dir")
            try:
                folder.mkdir(parents=True, exist_ok=True)
                probe = folder / f".write-test-{os.getpid()}"
                probe.write_bytes(b"")
                probe.unlink()
            except OSError as e:
                raise SimulatorError(f"[dem] checkpoint_dir {folder}: cannot write there ({e.strerror}); give a "
                                     "writable folder") from None

    def _checkpoint(self, cfg: Any, seed: int, threads: int) -> dict:
        """run_silo / run_heap's checkpoint arguments: with ``[dem] checkpoint_every_s``, a file in the checkpoint
        folder named by the run's config, seed, thread count and DEM version, so a rerun of the same run resumes
        it bit for bit and any other run (another thread count or DEM version included) starts afresh."""
        every = self.experiment.dem_checkpoint_every_s
        if every is None:
            return {}
        from dem.config import config_to_dict
        from dem.summary import code_version

        key = json.dumps({"config": config_to_dict(cfg), "seed": int(seed), "threads": int(threads),
                          "dem": code_version()}, sort_keys=True, default=str)
        name = hashlib.sha256(key.encode()).hexdigest()[:24] + ".ckpt"
        return {"checkpoint": self.experiment.checkpoint_dir() / name, "checkpoint_every_s": every}

    def __call__(self, params: dict[str, float], seed: int, threads: int = 1) -> RunOutcome:
        cfg = self._config(params)
        if self.experiment.dem_scenario == "heap":
            return self._heap(cfg, seed, threads)
        from dem.silo import run_silo

        r = run_silo(cfg, out_dir=None, threads=threads, seed=int(seed), progress=False,
                     **self._checkpoint(cfg, seed, threads))
        summary = dict(getattr(r, "summary", {}) or {})
        status, reason, value = self._measured(r.status, r.reason, summary)
        rate = self.experiment.measurement.is_rate  # else the value is another quantity read from the summary
        return RunOutcome(status=status, rate_kg_s=r.rate_kg_s if rate else value,
                          rate_stderr_kg_s=r.rate_stderr_kg_s if rate else None,
                          times_s=np.asarray(r.times_s, dtype=float), mass_kg=np.asarray(r.mass_in_silo_kg, dtype=float),
                          wall_s=r.wall_s, reason=reason, dem_version=_dem_version(summary), summary=summary)

    def _heap(self, cfg: Any, seed: int, threads: int) -> RunOutcome:
        """One heap run: its value of the measured quantity (and the angle's standard error), no mass series."""
        from dem.heap import run_heap

        r = run_heap(cfg, out_dir=None, threads=threads, seed=int(seed), progress=False,
                     **self._checkpoint(cfg, seed, threads))
        summary = dict(r.summary or {})
        status, reason, value = self._measured(r.status, r.reason, summary)
        angle = status == "ok" and self.experiment.measurement.quantity == "heap_angle"
        # the fit's standard error: the azimuthal spread of this heap's sector slopes over sqrt(n), a record of the
        # run (reports show it), not the seed-to-seed scatter a heap run's angle has (larger: a heap varies as a
        # whole between seeds; docs/physics.md, "The angle"). Where it stands in as one run's error (a point
        # validated from one run, bayescal.diagnostics.validate) the surrogate's run scatter bounds it from below
        stderr = r.angle_stderr_deg if angle else None
        return RunOutcome(status=status, rate_kg_s=value, rate_stderr_kg_s=stderr, wall_s=r.wall_s, reason=reason,
                          dem_version=_dem_version(summary), summary=summary)

    def _measured(self, status: str, reason: str, summary: dict) -> tuple[str, str, float | None]:
        """(status, reason, value) of a run: the value of the experiment's measured quantity other than the rate,
        read from the run's summary (bayescal.experiment.observables); a run whose summary does not give it
        fails with the reason. None for the rate (the run's own fit gives it)."""
        from bayescal.experiment.observables import ObservableError, extract

        q = self.experiment.measurement.quantity
        if status != "ok" or q == "rate":
            return status, reason, None
        try:
            return status, reason, extract(q, summary)
        except ObservableError as e:
            return "failed", f"{q}: {e}", None


def _dem_version(summary: dict) -> str | None:
    """The DEM version a run's summary records, else the installed package's."""
    version = summary.get("dem_version")
    if version is None:
        try:
            import dem

            version = getattr(dem, "__version__", None)
        except ImportError:  # pragma: no cover
            pass
    return None if version is None else str(version)


def registered_simulators() -> dict[str, Any]:
    """The entry points of :data:`ENTRY_POINT_GROUP` by name (not loaded)."""
    from importlib.metadata import entry_points

    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def resolve_simulator(spec: str, experiment: Experiment) -> Callable[..., RunOutcome]:
    """A simulator from ``spec``: ``"pkg.module:name"`` or a name registered in :data:`ENTRY_POINT_GROUP`
    (``"dem"`` -> :class:`DemSimulator`). A class is instantiated with the experiment; anything else must be
    the simulator itself."""
    if ":" in spec:
        mod_name, attr = spec.split(":", 1)
        try:
            mod = importlib.import_module(mod_name)
        except ImportError as e:
            raise SimulatorError(f"simulator {spec!r}: cannot import {mod_name}: {e}") from None
        obj = getattr(mod, attr, None)
        if obj is None:
            raise SimulatorError(f"simulator {spec!r}: {mod_name} has no attribute {attr!r}")
    else:
        known = registered_simulators()
        if spec not in known:
            names = ", ".join(sorted(known)) or "none"
            raise SimulatorError(f"simulator {spec!r} is not registered in the entry-point group {ENTRY_POINT_GROUP} "
                                 f"(registered: {names}); give 'package.module:callable', or reinstall the package "
                                 f"that registers it (pip install -e . for this checkout's)")
        try:
            obj = known[spec].load()
        except Exception as e:  # a broken plug-in package: name it, not the import machinery
            raise SimulatorError(f"simulator {spec!r} ({known[spec].value}) cannot be loaded: "
                                 f"{type(e).__name__}: {e}") from None
    if inspect.isclass(obj):
        obj = obj(experiment)
    if not callable(obj):
        raise SimulatorError(f"simulator {spec!r} is not callable")
    return obj


def _accepts_threads(sim: Callable) -> bool:
    try:
        sig = inspect.signature(sim)
    except (TypeError, ValueError):
        return True
    return "threads" in sig.parameters or any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values())


def execute_run(sim: Callable, params: dict[str, float], seed: int, threads: int = 1) -> RunOutcome:
    """Run one simulation, never raising: an exception becomes a ``failed`` outcome with its reason."""
    started = utc_now()
    t0 = time.perf_counter()
    try:
        if _accepts_threads(sim):
            out = sim(params, seed, threads=threads)
        else:
            out = sim(params, seed)
        if not isinstance(out, RunOutcome):
            out = RunOutcome(**{k: getattr(out, k) for k in ("status", "rate_kg_s", "rate_stderr_kg_s", "times_s",
                                                              "mass_kg", "wall_s", "reason") if hasattr(out, k)})
    except Exception as e:  # a crashing run is recorded, not fatal to the campaign
        tb = traceback.extract_tb(e.__traceback__)
        where = f" at {tb[-1].filename}:{tb[-1].lineno}" if tb else ""
        out = RunOutcome(status="failed", reason=f"{type(e).__name__}: {e}{where}")
    if out.status not in ("ok", "failed"):
        out.reason = f"simulator returned unknown status {out.status!r}" + (f"; {out.reason}" if out.reason else "")
        out.status = "failed"
    if out.wall_s is None:
        out.wall_s = time.perf_counter() - t0
    out.started_at = started
    out.finished_at = utc_now()
    out.host = socket.gethostname()
    return out


def available_cores() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover
        return max(1, os.cpu_count() or 1)


def check_parallel(workers: int | None, threads: int | None, cores: int) -> None:
    """Refuse (one line) a request of workers / threads per run that ``cores`` cannot give."""
    for name, v in (("--workers", workers), ("--threads-per-run", threads)):
        if v is not None and v < 1:
            raise BayescalError(f"{name} must be >= 1 (got {v})")
    if workers is not None and threads is not None and workers * threads > cores:
        raise BayescalError(f"--workers {workers} x --threads-per-run {threads} = {workers * threads} exceeds the "
                            f"{cores} cores of this machine")
    if threads is not None and threads > cores:
        raise BayescalError(f"--threads-per-run {threads} exceeds the {cores} cores of this machine")
    if workers is not None and workers > cores:
        raise BayescalError(f"--workers {workers} exceeds the {cores} cores of this machine")


def scheduler_endpoint(address: str) -> tuple[str, int]:
    """(host, port) of a Dask scheduler address, ``HOST:PORT`` or ``SCHEME://HOST:PORT`` with a scheme of
    :data:`SCHEDULER_SCHEMES`; a one-line error otherwise."""
    scheme, sep, rest = address.partition("://")
    host, _, port = (rest if sep else address).rpartition(":")
    host = host.strip("[]")  # an IPv6 host is written [::1]:8786
    if (sep and scheme not in SCHEDULER_SCHEMES) or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise BayescalError(f"--scheduler {address!r} is not a Dask scheduler address: give HOST:PORT or "
                            f"tcp://HOST:PORT (schemes {', '.join(SCHEDULER_SCHEMES)}), as `dask scheduler` prints "
                            f"it, e.g. tcp://10.0.0.5:8786")
    return host, int(port)


def check_before_running(workers: int | None, threads: int | None, scheduler: Any) -> None:
    """What a campaign's command checks before it creates anything: the workers and threads per run this
    machine's cores hold, or (a scheduler address) its form and that something listens there (one line each;
    a Dask cluster's cores are checked once connected, before any run is sent)."""
    if scheduler is None:
        check_parallel(workers, threads, available_cores())
        return
    if not isinstance(scheduler, str):  # a Client or a cluster object: already connected
        return
    host, port = scheduler_endpoint(scheduler)
    try:
        socket.create_connection((host, port), timeout=SCHEDULER_PROBE_S).close()
    except OSError as e:
        raise BayescalError(f"--scheduler {scheduler}: cannot reach the Dask scheduler ({e.strerror or e}); start it "
                            f"(`dask scheduler`, docs/cluster.md) or give its address") from None


def plan_parallel(workers: int | None, threads: int | None, cores: int, n_runs: int) -> tuple[int, int]:
    """Workers and threads per run with workers * threads <= cores (an explicit request above it is an
    error). Defaults: one single-threaded run per core; fewer runs than cores give each run more threads."""
    check_parallel(workers, threads, cores)
    w = workers if workers is not None else (cores // threads if threads is not None else cores)
    w = max(1, min(w, max(1, n_runs)))
    t = threads if threads is not None else max(1, cores // w)
    return w, t


class _Backend:
    def lost(self, e: Exception) -> BayescalError:
        """The error that ends the campaign when the machinery, not a run, failed (``execute_run`` never
        raises): a worker process died (killed, out of memory) or could not start."""
        return BayescalError(f"a worker process was lost ({type(e).__name__}: {e}); its runs are kept pending: "
                             f"rerun the same command to resume (--workers 1 runs in this process)")


class _Serial(_Backend):
    """Runs a submitted job on ``wait``: in this process, one at a time."""

    class _F:
        def __init__(self, fn: Callable, args: tuple):
            self.fn, self.args, self._r = fn, args, None

        def result(self) -> Any:
            if self._r is None:
                self._r = self.fn(*self.args)
            return self._r

    def submit(self, fn: Callable, *args: Any) -> Any:
        return self._F(fn, args)

    def wait_first(self, futures: set) -> set:
        f = next(iter(futures))
        f.result()
        return {f}

    def cancel(self, futures: set) -> None:
        pass

    def close(self) -> None:
        pass


def _worker_init(parent_pid: int) -> None:
    """A pool worker leaves SIGINT to its parent, which stops the workers with SIGTERM; SIGTERM ends the run in
    flight through the simulator's own clean-up (a command's process group is killed) and then the worker
    (:func:`_pooled`). A watcher thread sends it that SIGTERM once ``parent_pid`` is no longer its parent (the
    parent died, kill -9 included), so no worker outlives the campaign's process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _end_worker)
    threading.Thread(target=_watch_parent, args=(parent_pid,), name="bayescal-parent-watch", daemon=True).start()


def _end_worker(signum: int, frame: Any) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a second one ends the worker at once
    raise SystemExit(128 + signum)


def _watch_parent(parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(PARENT_POLL_S)
    signal.pthread_kill(threading.main_thread().ident, signal.SIGTERM)  # the main thread runs the simulator


def _pooled(fn: Callable, *args: Any) -> Any:
    """``fn(*args)`` in a pool worker; a worker told to end leaves once the run's clean-up has run, instead of
    reporting to a pool that is going away."""
    try:
        return fn(*args)
    except SystemExit as e:
        os._exit(e.code if isinstance(e.code, int) else 1)


class _Pool(_Backend):
    def __init__(self, workers: int):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        self.ex = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                      initializer=_worker_init, initargs=(os.getpid(),))

    def submit(self, fn: Callable, *args: Any) -> Any:
        return self.ex.submit(_pooled, fn, *args)

    def wait_first(self, futures: set) -> set:
        from concurrent.futures import FIRST_COMPLETED, wait

        return set(wait(futures, return_when=FIRST_COMPLETED).done)

    def cancel(self, futures: set) -> None:
        for f in futures:
            f.cancel()
        # an interruption must not wait for runs in flight (a DEM run can take minutes): stop the workers, and
        # wait for them to end their runs' processes (_worker_init) before the campaign's process exits
        procs = list(getattr(self.ex, "_processes", {}).values())
        for proc in procs:
            try:
                proc.terminate()
            except Exception:  # pragma: no cover
                pass
        deadline = time.monotonic() + WORKER_STOP_S
        for proc in procs:
            proc.join(max(0.0, deadline - time.monotonic()))

    def close(self) -> None:
        self.ex.shutdown(wait=True, cancel_futures=True)


DASK_LOGGERS = ("distributed", "tornado", "asyncio")  # Dask's own logging, and that of what it runs on


def _quiet_dask() -> dict[logging.Logger, int]:
    """Dask's loggers (:data:`DASK_LOGGERS` and their children with a level of their own) raised to CRITICAL:
    a lost scheduler or worker is said in the campaign's one line, not in Dask's tracebacks. Returns the
    levels to restore."""
    names = [n for n in logging.Logger.manager.loggerDict if n.split(".")[0] in DASK_LOGGERS]
    loggers = {logging.getLogger(n) for n in (*DASK_LOGGERS, *names)}
    saved = {lg: lg.level for lg in loggers}
    for lg in loggers:
        lg.setLevel(logging.CRITICAL)
    return saved


class _Dask(_Backend):
    def __init__(self, scheduler: Any, threads_per_run: int):
        try:
            from distributed import Client
        except ImportError as e:  # pragma: no cover
            raise BayescalError(f"--scheduler needs dask.distributed: {e}") from None
        self._levels = _quiet_dask()
        if isinstance(scheduler, Client):
            self.client, self._own = scheduler, False
        else:
            address = getattr(scheduler, "scheduler_address", scheduler)
            try:
                self.client, self._own = Client(address, timeout="20s"), True
            except (OSError, TimeoutError) as e:
                self._restore_logging()
                raise BayescalError(f"--scheduler {address}: cannot connect to the Dask scheduler ({e})") from None
        self.address = self.client.scheduler.address
        try:
            self._wait_for_a_worker()
            self._check_threads(threads_per_run)
            self.resources, self._slots = self._plan_resources(threads_per_run)
        except BaseException:
            self.close()
            raise

    def slots(self) -> int:
        """Runs the workers can execute at once: their task threads, or with a ``cores`` resource, per worker the
        smaller of its threads and how many runs' threads its cores hold."""
        return self._slots

    def _wait_for_a_worker(self) -> None:
        try:
            self.client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except (TimeoutError, OSError):
            raise BayescalError(f"no Dask worker joined the scheduler {self.address} within {WORKER_WAIT_S:g} s; start "
                                f"workers with `dask worker {self.address} --nthreads 1 --resources "
                                f"\"{CORES_RESOURCE}=C\"` (see docs/cluster.md)") from None

    def _plan_resources(self, threads: int) -> tuple[dict[str, float] | None, int]:
        """(the resources each run is submitted with, the runs in flight at once). Workers that declare a
        ``cores`` resource get runs only where it holds ``threads``, so runs never oversubscribe them; with no
        worker declaring it a run may only have one thread (a Dask task thread is all it is sure to own)."""
        info = self.client.scheduler_info()["workers"]
        offered = {w: float((i.get("resources") or {}).get(CORES_RESOURCE, 0.0)) for w, i in info.items()}
        declared = {w: c for w, c in offered.items() if c > 0}
        if not declared:
            if threads > 1:
                raise BayescalError(f"--threads-per-run {threads} on Dask needs workers that declare their cores: "
                                    f"start them with `dask worker ... --resources \"{CORES_RESOURCE}={threads}\"` (or "
                                    f"more) so runs never oversubscribe a machine, or use --threads-per-run 1")
            return None, max(1, sum(i["nthreads"] for i in info.values()))
        fits = {w: c for w, c in declared.items() if c >= threads}
        if not fits:
            most = max(declared.values())
            fewer = f" or use --threads-per-run {int(most)}" if most >= 1 else ""
            raise BayescalError(f"no Dask worker of {self.address} offers the resource {CORES_RESOURCE}={threads} that "
                                f"--threads-per-run {threads} needs (the most one offers is {most:g}); start workers "
                                f"with --resources \"{CORES_RESOURCE}={threads}\"{fewer}")
        return {CORES_RESOURCE: threads}, max(1, sum(min(info[w]["nthreads"], int(c // threads))
                                                     for w, c in fits.items()))

    def _check_threads(self, threads: int) -> None:
        """Refuse more threads per run than a worker has cores: Numba refuses them, so every run sent to
        that worker would fail. (A worker's Dask ``nthreads`` is its task slots, which may be fewer.)"""
        try:
            cores = self.client.run(available_cores)  # worker address -> its cores
        except Exception as e:  # a worker that cannot import bayescal could not run a single run either
            raise BayescalError(f"the Dask workers of {self.address} cannot run bayescal ({type(e).__name__}: "
                                f"{e}); install this package where the workers run") from None
        short = {w: c for w, c in cores.items() if c < threads}
        if short:
            worker, c = min(short.items(), key=lambda wc: wc[1])
            raise BayescalError(f"--threads-per-run {threads} exceeds the {c} cores of Dask worker {worker} "
                                f"(scheduler {self.address}); use --threads-per-run {min(cores.values())} or less")

    def _connected(self) -> bool:
        return self.client.status == "running"  # "connecting" / "closed" once the scheduler is gone

    def lost(self, e: Exception) -> BayescalError:
        if self._connected():
            return super().lost(e)
        return SchedulerLostError(f"lost the Dask scheduler {self.address} ({type(e).__name__}); done runs are "
                                  f"kept and runs in flight went back to pending: rerun the same command to resume")

    def submit(self, fn: Callable, *args: Any) -> Any:
        return self.client.submit(fn, *args, pure=False, resources=self.resources)

    def wait_first(self, futures: set) -> set:
        from distributed import wait

        return set(wait(list(futures), return_when="FIRST_COMPLETED").done)

    def cancel(self, futures: set) -> None:
        if futures and self._connected():
            self.client.cancel(list(futures))

    def close(self) -> None:
        try:
            if self._own:
                self.client.close(timeout=5)
        finally:
            self._restore_logging()

    def _restore_logging(self) -> None:
        for lg, level in self._levels.items():
            lg.setLevel(level)


@contextmanager
def _sigterm_interrupts() -> Any:
    """SIGTERM ends a campaign as Ctrl-C does (KeyboardInterrupt: the runs in flight and their processes are
    stopped, the store released, exit 130), where Python can take signals: in the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, before)


def run_campaign(store: CampaignStore, simulator: Callable, *, workers: int | None = None,
                 threads_per_run: int | None = None, scheduler: Any = None, progress: bool = True,
                 retry_failed: bool = False, log: Callable[[str], None] | None = None) -> dict[str, int]:
    """Run every pending (and interrupted) run of ``store`` with ``simulator``, holding the campaign's
    lock; return counts."""
    log = log or LOGGER.info
    with store.lock(), _sigterm_interrupts():
        reset = store.reset_interrupted()
        if reset:
            log(f"resuming: {reset} interrupted run(s) put back to pending")
        if retry_failed:
            n = store.requeue_failed()
            if n:
                log(f"retrying {n} failed run(s)")
        todo = store.pending()
        result = {"reset": reset, "ran": 0, "done": 0, "failed": 0, "lost": 0}
        if not todo:
            return result
        if scheduler is not None:
            threads = threads_per_run or 1
            backend: Any = _Dask(scheduler, threads)
            window = workers or backend.slots()
            where = f"Dask scheduler {backend.address}, {window} in flight"
        else:
            window, threads = plan_parallel(workers, threads_per_run, available_cores(), len(todo))
            backend = _Serial() if window == 1 else _Pool(window)
            where = f"{window} worker(s) x {threads} thread(s)"
        log(f"running {len(todo)} run(s): {where}")

        from tqdm import tqdm

        bar = tqdm(total=len(todo), unit="run", desc="design", file=sys.stderr, disable=not progress,
                   dynamic_ncols=True, smoothing=0.1)
        inflight: dict[Any, int] = {}
        queue = list(todo)
        try:
            while queue or inflight:
                while queue and len(inflight) < window:
                    run = queue.pop(0)
                    if not store.claim(run.run_id):
                        continue
                    fut = backend.submit(execute_run, simulator, run.params, run.seed, threads)
                    inflight[fut] = run.run_id
                if not inflight:
                    break
                try:
                    finished = backend.wait_first(set(inflight))
                except Exception as e:
                    raise backend.lost(e) from None
                for fut in finished:
                    try:
                        out = fut.result()
                    except Exception as e:  # the runs in flight go back to pending, to be redone
                        raise backend.lost(e) from None
                    run_id = inflight.pop(fut)
                    written = store.complete(run_id, out)
                    LOGGER.debug("run %d: %s, %s kg/s, %.1f s on %s", run_id, written or "lost (not claimed)",
                                 "-" if out.rate_kg_s is None else f"{out.rate_kg_s:.4g}", out.wall_s or 0.0, out.host)
                    if written is not None:
                        result["ran"] += 1
                        result[written] += 1
                    else:
                        result["lost"] += 1
                    bar.update(1)
                    bar.set_postfix(done=result["done"], failed=result["failed"], refresh=False)
        except BaseException:
            backend.cancel(set(inflight))
            store.release()
            raise
        finally:
            bar.close()
            backend.close()
        return result

