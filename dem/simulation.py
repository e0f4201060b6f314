"""`Simulation`: the particle state and the Python side of the compiled loop.

It owns the arrays, sizes the neighbour list (and grows it when the compiled loop asks), splits a
run into calls of the compiled loop (`dem.engine._advance`) at record / output boundaries, and turns status codes into
exceptions-free results. Scenario code (`dem.silo`) and the physics tests build on it directly.
"""

from __future__ import annotations

import contextlib
import math
import threading
from dataclasses import dataclass

import numba
import numpy as np

from dem import engine
from dem.constants import GRAVITY_M_S2
from dem.contact import HISTORY_WIDTH, HISTORY_WIDTH_EPSD
from dem.materials import P_ROLL_MODEL, ROLL_EPSD, PairLaw
from dem.walls import W_ACTIVE, WALL_ROW


# A Numba threading layer may not be entered from two Python threads at once (workqueue aborts): parallel
# runs in one process take turns. Serial runs need no threading layer and overlap (the loop releases the GIL).
_PARALLEL_LOCK = threading.Lock()
_NO_LOCK = contextlib.nullcontext()
# the velocity the non-viscous damping's sign is judged with (dem.config ContactConfig.damping_velocity)
DAMPING_VELOCITIES = ("half_step", "yade")


@dataclass
class StepReport:
    status: int
    steps: int
    particle_steps: int

    @property
    def ok(self) -> bool:
        return self.status == engine.OK

    @property
    def reason(self) -> str:
        return engine.STATUS_TEXT.get(self.status, "")


class Simulation:
    """Spheres between analytic walls, advanced by Hertz-Mindlin DEM.

    positions_m (N, 3), radii_m (N,), density_kg_m3: the spheres. law_pp / law_pw: the particle-particle
    and particle-wall contact constants. walls: rows from `dem.walls`. The domain box bounds the cell grid
    and defines "outside" (a sphere beyond domain_hi[0] from the axis or above domain_hi[2] is a
    blow-up). Spheres below exit_z_m leave: removed ("remove") or put back at a random free spot of
    reinsert_box = (r_max, z_lo, z_hi) ("recirculate"). local_damping: YADE's non-viscous damping lambda
    (0 = none), its sign judged with the previous half step's velocity (damping_velocity "half_step") or, as
    YADE does, with the velocity at the step's time ("yade"; see dem.engine._update_particles).
    """

    def __init__(self, positions_m, radii_m, density_kg_m3, law_pp: PairLaw, law_pw: PairLaw, walls, dt_s,
                 *, domain_lo_m, domain_hi_m, gravity_m_s2=(0.0, 0.0, -GRAVITY_M_S2), skin_m=None, exit_z_m=-math.inf,
                 exit_mode="remove", reinsert_box=None, velocities_m_s=None, threads=None, seed=0,
                 local_damping=0.0, damping_velocity="half_step"):
        pos = np.ascontiguousarray(positions_m, dtype=np.float64).reshape(-1, 3)
        n = pos.shape[0]
        self.n_inserted = n
        self.pos = pos.copy()
        self.vel = np.zeros((n, 3)) if velocities_m_s is None else np.array(velocities_m_s, dtype=np.float64)
        self.omega = np.zeros((n, 3))
        self.radius = np.ascontiguousarray(np.broadcast_to(radii_m, (n,)), dtype=np.float64).copy()
        self.mass = density_kg_m3 * 4.0 / 3.0 * math.pi * self.radius**3
        self.inv_mass = 1.0 / self.mass
        self.inv_inertia = 1.0 / (0.4 * self.mass * self.radius**2)
        self.active = np.ones(n, dtype=np.int8)
        self.ids = np.arange(n, dtype=np.int64)  # original numbering: the compiled loop sorts spheres in space
        self.pos_ref = self.pos.copy()
        self.dt_s = float(dt_s)
        self.gravity = np.asarray(gravity_m_s2, dtype=np.float64)
        if not 0.0 <= local_damping < 1.0:
            raise ValueError(f"local_damping = {local_damping} must lie in [0, 1)")
        self.local_damping = float(local_damping)
        if damping_velocity not in DAMPING_VELOCITIES:
            raise ValueError(f"damping_velocity = {damping_velocity!r} must be one of {DAMPING_VELOCITIES}")
        self.damping_on_step = damping_velocity == "yade"
        self.skin_m = float(skin_m if skin_m is not None else 0.5 * 2.0 * self.radius.mean())
        self.domain_lo = np.asarray(domain_lo_m, dtype=np.float64)
        self.domain_hi = np.asarray(domain_hi_m, dtype=np.float64)
        self.law_pp = law_pp.as_array()
        self.law_pw = law_pw.as_array()
        self.walls = np.ascontiguousarray(np.array(walls, dtype=np.float64).reshape(-1, WALL_ROW))
        if self.walls.shape[0] > 63:
            raise ValueError(f"{self.walls.shape[0]} walls: at most 63 (the compiled loop keeps a bit mask per sphere)")
        self.exit_z_m = float(exit_z_m)
        self.exit_mode = {"remove": engine.EXIT_REMOVE, "recirculate": engine.EXIT_RECIRCULATE}[exit_mode]
        self.reinsert_box = np.asarray(reinsert_box if reinsert_box is not None else (0.0, 0.0, 0.0), dtype=float)
        epsd = ROLL_EPSD in (int(self.law_pp[P_ROLL_MODEL]), int(self.law_pw[P_ROLL_MODEL]))
        self.history_width = HISTORY_WIDTH_EPSD if epsd else HISTORY_WIDTH
        self.wall_hist = np.zeros((n * self.walls.shape[0], self.history_width))
        self.threads = int(threads or numba.get_num_threads())
        numba.set_num_threads(self.threads)
        n_chunks = self.threads if n >= 64 * self.threads else 1
        self.chunk_bounds = np.linspace(0, n, n_chunks + 1).astype(np.int64)
        self.fbuf = np.zeros((n_chunks, n, 3))
        self.tbuf = np.zeros((n_chunks, n, 3))
        self.stats = np.zeros((n_chunks, engine.N_STATS))
        self.counters = np.zeros(engine.N_COUNTERS)
        self.counters[engine.C_NEED_REBUILD] = 1.0
        self.row_start = np.zeros(n + 1, dtype=np.int64)
        self._allocate_list(max(16, 8 * n))
        self.time_s = 0.0
        self.n_records = 0
        engine.seed_rng(int(seed))

    def _allocate_list(self, capacity: int) -> None:
        capacity = int(capacity)
        old_pairs = int(self.row_start[-1])
        nbr = np.zeros(capacity, dtype=np.int32)
        hist = np.zeros((capacity, self.history_width))
        if hasattr(self, "nbr"):
            nbr[:old_pairs] = self.nbr[:old_pairs]
            hist[:old_pairs] = self.hist[:old_pairs]
        self.nbr, self.hist = nbr, hist
        self.spare_nbr = np.zeros(capacity, dtype=np.int32)
        self.spare_hist = np.zeros((capacity, self.history_width))

    # not part of the state: work arrays the compiled loop overwrites before it reads them (force buffers
    # are zero between steps, the spare list is written at each rebuild, the statistics at each step), and
    # the thread count of this process. The chunk bounds are state: the loop moves them at each list rebuild
    # (engine._balance_chunks) and the order in which forces are summed depends on them.
    NOT_STATE = ("fbuf", "tbuf", "spare_nbr", "spare_hist", "stats", "threads")

    def state(self) -> dict:
        """Everything that determines the rest of the run, for checkpoints: the attributes without the
        work arrays, the pair list cut to the pairs it holds (at 1 mm: 52 MB instead of 96 MB)."""
        state = {k: v for k, v in self.__dict__.items() if k not in self.NOT_STATE}
        n_pairs = int(self.row_start[-1])
        state["nbr"], state["hist"] = self.nbr[:n_pairs], self.hist[:n_pairs]
        state["list_capacity"] = int(self.nbr.shape[0])
        return state

    def load_state(self, state: dict) -> None:
        """Continue from a `state()` of the same run (same config, seed and thread count)."""
        state = dict(state)
        capacity = state.pop("list_capacity")
        bounds = state.pop("chunk_bounds", None)
        if bounds is not None and bounds.shape == self.chunk_bounds.shape:  # else resumed at another thread count
            self.chunk_bounds = bounds
        for key, value in state.items():
            setattr(self, key, value)
        self._allocate_list(capacity)  # the full-size list back, with its spare

    @property
    def particle_steps(self) -> int:
        """Sum over steps of the spheres in the system, as LIGGGHTS counts them."""
        return int(self.counters[engine.C_PARTICLE_STEPS])

    def set_wall_active(self, index: int, active: bool) -> None:
        self.walls[index, W_ACTIVE] = float(active)

    def run(self, n_steps: int, *, record_every: int = 0, records: np.ndarray | None = None,
            diag_last: bool = False) -> tuple[StepReport, int]:
        """Advance n_steps (fewer if the run fails). Appends records (see engine._advance) into `records`
        from row `self.n_records`; returns (report, number of records now held)."""
        if records is None:
            records = np.zeros((0, engine.N_RECORD_COLUMNS))
        done = 0
        status = engine.OK
        parallel = self.chunk_bounds.shape[0] > 2
        advance = engine.advance_build(parallel, self.law_pp)
        while done < n_steps:
            with _PARALLEL_LOCK if parallel else _NO_LOCK:
                status, steps, self.n_records, needed = advance(
                    n_steps - done, self.dt_s, self.pos, self.vel, self.omega, self.radius, self.mass,
                    self.inv_mass, self.inv_inertia, self.active, self.ids, self.pos_ref, self.row_start, self.nbr,
                    self.hist, self.spare_nbr, self.spare_hist, self.walls, self.wall_hist, self.law_pp,
                    self.law_pw, self.gravity, self.local_damping, self.damping_on_step, self.skin_m, self.domain_lo,
                    self.domain_hi, self.chunk_bounds, self.fbuf, self.tbuf, self.stats, self.exit_z_m, self.exit_mode,
                    self.reinsert_box, self.counters, int(record_every), records, self.n_records, bool(diag_last))
            done += steps
            self.time_s += steps * self.dt_s
            if status == engine.GROW_LIST:
                self._allocate_list(int(needed * 1.25) + 64)
                continue
            break
        return StepReport(status=status, steps=done, particle_steps=self.particle_steps), self.n_records

    # -- diagnostics of the last step run with diag_last=True ---------------------------------------
    def unbalanced_force_ratio(self) -> float:
        """YADE's unbalancedForce: mean |net force| per sphere over mean |contact force| per contact."""
        n_active = max(1, self.n_active)
        n_contacts = self.stats[:, engine.S_N_CONTACTS].sum()
        if n_contacts == 0:
            return math.inf
        mean_contact = self.stats[:, engine.S_SUM_CONTACT_F].sum() / n_contacts
        if mean_contact == 0.0:
            return math.inf
        return float(self.stats[:, engine.S_SUM_NET_F].sum() / n_active / mean_contact)

    def kinetic_energy_j(self) -> float:
        """Translational + rotational energy at the last diagnosed step (half-step velocities)."""
        return float(self.stats[:, engine.S_KINETIC].sum())

    @property
    def n_active(self) -> int:
        return int(np.count_nonzero(self.active == engine.ACTIVE))

    def state_bytes_per_particle(self) -> float:
        arrays = [self.pos, self.vel, self.omega, self.radius, self.mass, self.inv_mass, self.inv_inertia,
                  self.active, self.pos_ref, self.wall_hist, self.fbuf, self.tbuf, self.row_start, self.nbr,
                  self.hist, self.spare_nbr, self.spare_hist]
        return sum(a.nbytes for a in arrays) / max(1, self.n_inserted)
