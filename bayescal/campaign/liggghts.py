"""The LIGGGHTS 3.8 preset of the command simulator: the seed paper's silo discharged in LIGGGHTS.

``[simulator] name = "liggghts"`` (docs/simulators.md, ``experiments/liggghts_silo.toml``). Each run fills the
shipped deck ``decks/liggghts_silo.in`` (package data; the contact model, walls and observable of the benchmark's
reference input ``bench/liggghts/in.silo``: Hertz with tangential history, CDT rolling friction, the hopper as the
STL mesh :mod:`dem.stl` writes, the cylinder and the plug as wall primitives), runs ``liggghts -in in.silo`` in
a scratch folder (``mpirun -np T`` in front with more than one thread, on the processor grid
:func:`processor_grid` chooses for the box) and fits the rate to the ``mass.csv`` the deck writes: time since the
plug was removed and the mass of the grains whose centre is above the outlet plane, sampled at ``record_hz``,
fitted like the load-cell files (:mod:`bayescal.campaign.command`).

Parameters are taken by NAME: an experiment parameter must be named after one of :data:`CALIBRATABLE` (LIGGGHTS'
``coefficientFriction``, ``coefficientRollingFriction``, ``coefficientRestitution`` of the grain pair and of the
grain-wall pair, the grain density, Young's modulus and Poisson ratio); the others keep their option values,
whose defaults are ``bench/liggghts/in.silo``'s. Derived per run (:meth:`LiggghtsSimulator.run_values`):

* ``dt_s`` = ``dt_fraction_of_rayleigh`` x the grains' Rayleigh time at the run's density and stiffness
  (:func:`dem.materials.rayleigh_time_s`; 0.2 is the project DEM's default, ``[run] dt_fraction_of_rayleigh``);
* ``record_steps`` = round(1 / (record_hz dt)); the settle and discharge step counts are rounded up to whole
  record periods, so the samples fall at exact multiples of 1 / record_hz after the opening (the first one
  period after it: fix print writes at step multiples);
* ``insert_seed``: LIGGGHTS' insertion wants a prime above 10000: the smallest prime >= 10007 + (seed mod 1e8);
* the fill region: a cylinder one grain diameter inside the wall, from half a grain above the hopper top up to
  the height that holds the grains at ``fill_packing_fraction`` (LIGGGHTS' ``insert/pack`` places them at
  random without overlap, then they settle on the plug for ``settle_s``).
* ``px py pz``: the ``processors`` grid of the run's ``threads`` MPI ranks, :func:`processor_grid` of the box
  (1 1 1 for one thread). A run on more than one rank whose output does not show that grid (``mpirun`` started
  separate serial copies: a ``liggghts`` built without MPI, or against another MPI) is recorded failed.

The options, checks, geometry and step counts it shares with the YADE preset (:mod:`bayescal.campaign.yade`)
are :mod:`bayescal.campaign.silo_preset`'s.
"""

from __future__ import annotations

import math
import re
from dataclasses import field
from pathlib import Path
from typing import Annotated, Any

from bayescal.campaign import silo_preset
from bayescal.campaign.command import CommandSpec, OUTPUT_LOG
from bayescal.campaign.runner import RunOutcome
from bayescal.campaign.silo_preset import BOX_BOTTOM_DEPTH_M, SiloOptions, SiloPreset
from dem.materials import rayleigh_time_s
from dem.schema import Field, Number, Text, table
from dem.stl import hopper_triangles, stl_text

DECK = "liggghts_silo.in"  # in bayescal/campaign/decks/
INPUT, MESH, RECORD, LOG = "in.silo", "cone.stl", "mass.csv", "log.liggghts"  # names in the run folder (the deck's)
INSTALL_HINT = "install LIGGGHTS 3.8 (Debian / Ubuntu: apt-get install liggghts) or set simulator.options.binary"
CALIBRATABLE = ("friction", "rolling_friction", "restitution", "density_kg_m3", "wall_friction",
                "wall_rolling_friction", "wall_restitution", "youngs_modulus_pa", "poisson_ratio")
BOX_MARGIN_M = 0.005  # the simulation box reaches this far beyond the cylinder, and BOX_BOTTOM_DEPTH_M below the outlet
SEED_BASE = 10007  # the smallest prime above 10000
GRID_MIN_WIDTH_DIAMETERS = 4.0  # a sub-domain cut across is at least this many grains wide (see processor_grid)


@table
class LiggghtsOptions(SiloOptions):
    """``[simulator.options]`` of ``name = "liggghts"``: the silo's (:class:`SiloOptions`) and LIGGGHTS' own;
    defaults: ``bench/liggghts/in.silo``'s silo-8k."""

    rolling_friction: Annotated[Number, Field(ge=0, description="grain-grain rolling friction (CDT)")] = 0.01
    restitution: Annotated[Number, Field(gt=0, le=1, description="grain-grain restitution")] = 0.5
    poisson_ratio: Annotated[Number, Field(gt=0, lt=0.5, description="grains' Poisson ratio")] = 0.25
    wall_rolling_friction: Annotated[Number, Field(ge=0, description="grain-wall rolling friction")] = 0.01
    wall_restitution: Annotated[Number, Field(gt=0, le=1, description="grain-wall restitution")] = 0.6
    wall_poisson_ratio: Annotated[Number, Field(gt=0, lt=0.5, description="walls' Poisson ratio")] = 0.3
    dt_fraction_of_rayleigh: Annotated[Number, Field(gt=0, le=0.4, description="time step / Rayleigh time")] = 0.2
    binary: Annotated[Text, Field(description="the LIGGGHTS program")] = "liggghts"
    mpirun: Annotated[list[Text], Field(min_length=1, description=(
        "launcher put before it with threads > 1, followed by -np THREADS"))] = field(default_factory=lambda: ["mpirun"])


def insert_seed(seed: int) -> int:
    """A LIGGGHTS insertion seed for a run's seed: the smallest prime >= 10007 + (seed mod 1e8)."""
    n = SEED_BASE + int(seed) % 100_000_000
    while any(n % p == 0 for p in range(2, math.isqrt(n) + 1)):
        n += 1
    return n


def processor_grid(ranks: int, extents_m: tuple[float, float, float], min_width_m: float = 0.0) -> tuple[int, int, int]:
    """The MPI processor grid ``(px, py, pz)``, ``px * py * pz = ranks``, for a silo box of ``extents_m`` (x, y
    across the cylinder, z along its axis), cut into equal sub-domains as LIGGGHTS' ``processors`` does.

    The grains fill the bottom of the box (it is sized for the loose fill, which settles to about a third of its
    height) and drain downwards, so equal cuts along z would leave most of the grains to the lowest ranks, and
    more of them as the silo empties: LIGGGHTS' own choice (``* * *``, the least sub-domain surface) is
    ``1 1 2`` for 2 ranks in the tall silo box (``bench/liggghts/in.silo``), which hardly gains from the second
    process (BENCHMARKS.md, settle / discharge particle-steps/s of 2 processes over 1: 1.06 / 0.98 on the default
    grid, 2026-12-13; 1.88 / 1.86 on ``2 1 1``, 2026-12-16 21:52-22:08). Cuts across the axisymmetric
    bed share the grains alike at every moment (evenly for 2 and 4 ranks; the middle one of 3 slabs of the 110 mm
    cylinder holds about 45 % of its cross-section, still far better than a cut along z). So: the grid with
    the fewest cuts along z whose sub-domains are at least ``min_width_m`` wide in every direction that is cut,
    and among those the least sub-domain surface (the ghost atoms exchanged), x before y on a tie. When no grid
    is that wide, the one whose narrowest sub-domain is widest."""
    if ranks < 1:
        raise ValueError(f"ranks = {ranks}: must be >= 1")
    lx, ly, lz = map(float, extents_m)

    def key(g: tuple[int, int, int]) -> tuple:
        narrowest = min((e / n for e, n in zip((lx, ly, lz), g) if n > 1), default=math.inf)
        ax, ay, az = lx / g[0], ly / g[1], lz / g[2]
        surface = round((ax * ay + ay * az + ax * az) / (lx * ly + ly * lz + lx * lz), 12)  # ties exact
        return (narrowest < min_width_m, -min(narrowest, min_width_m), g[2], surface, -g[0])

    grids = [(px, py, ranks // (px * py)) for px in range(1, ranks + 1) if ranks % px == 0
             for py in range(1, ranks // px + 1) if (ranks // px) % py == 0]
    return min(grids, key=key)


def deck_text() -> str:
    """The shipped LIGGGHTS deck (a template of :mod:`bayescal.campaign.command`)."""
    return silo_preset.deck_text(DECK)


class LiggghtsSimulator(SiloPreset):
    """The silo preset with the shipped deck, the hopper mesh and the derived values (module docstring)."""

    name = "liggghts"
    options_class = LiggghtsOptions
    calibratable = CALIBRATABLE
    fixed = ("grains", "wall_youngs_modulus_pa", "wall_poisson_ratio")
    template_label = "the LIGGGHTS deck"
    install_hint = INSTALL_HINT

    def silo_spec(self, o: LiggghtsOptions, calibrated: list[str]) -> CommandSpec:
        mesh = stl_text(hopper_triangles(o.cylinder_diameter_m, o.outlet_diameter_m, o.hopper_half_angle_deg))
        command = (o.binary, "-in", INPUT, "-echo", "none", "-log", LOG)  # no -screen none: 3.8 crashes reading a mesh
        values = self.fixed_values(o, calibrated)
        values.update(skin_m=0.5 * o.diameter_m, box_half_width_m=values["cylinder_radius_m"] + BOX_MARGIN_M)
        return CommandSpec(command=command, templates={INPUT: deck_text()}, values=values, output=RECORD,
                           fit_fraction=tuple(o.fit_fraction), fit_time_s=o.fit_time_s, files={MESH: mesh})

    def run_values(self, params: dict[str, float], seed: int, threads: int) -> dict[str, Any]:
        v = super().run_values(params, seed, threads)
        o = self.opts
        dt = o.dt_fraction_of_rayleigh * rayleigh_time_s(v["radius_m"], v["density_kg_m3"], v["youngs_modulus_pa"],
                                                         v["poisson_ratio"])
        steps = self.step_values(dt)
        grid = processor_grid(int(threads), self.box_extents_m(), GRID_MIN_WIDTH_DIAMETERS * o.diameter_m)
        return {**v, **steps, "thermo_steps": steps["record_steps"], "insert_seed": insert_seed(seed),
                "px": grid[0], "py": grid[1], "pz": grid[2]}

    def box_extents_m(self) -> tuple[float, float, float]:
        """The x, y, z extents of the deck's simulation box (``region box``)."""
        v = self.spec.values
        return 2.0 * v["box_half_width_m"], 2.0 * v["box_half_width_m"], v["box_top_m"] + BOX_BOTTOM_DEPTH_M

    def argv(self, values: dict[str, Any]) -> list[str]:
        base = super().argv(values)
        threads = int(values["threads"])
        return base if threads == 1 else [*self.opts.mpirun, "-np", str(threads), *base]

    def _run(self, folder: Path, values: dict[str, Any], threads: int) -> RunOutcome:
        out = super()._run(folder, values, threads)
        if out.status == "ok":  # the grid LIGGGHTS ran on, from its output, in the run's summary
            out.summary["simulator"]["mpi_grid"] = next(iter(_grids(folder)), None)
        return out

    def record_problem(self, folder: Path, values: dict[str, Any]) -> str | None:
        output = (folder / OUTPUT_LOG).read_text(errors="replace")
        if int(values["threads"]) > 1:
            want = f"{values['px']} by {values['py']} by {values['pz']}"
            grids = _grids(folder)
            if not grids or any(g != want for g in grids):
                return (f"LIGGGHTS did not run on the {want} MPI processor grid of {values['threads']} ranks (its "
                        f"output says {', '.join(sorted(set(grids))) or 'no grid'}): the ranks were not one LIGGGHTS run "
                        f"(mpirun starts separate serial copies of a LIGGGHTS built without MPI or against another "
                        f"one: simulator.options.binary must use simulator.options.mpirun's MPI)")
        if "Less insertions than requested" in output:  # LIGGGHTS' fix insert warning: fewer grains than asked
            return (f"LIGGGHTS inserted fewer than the {values['grains']} grains asked for: lower "
                    f"simulator.options.fill_packing_fraction")
        return None

    def version(self, folder: Path, argv: list[str]) -> str:
        log = folder / LOG
        m = re.search(r"\(Version (\S+ [\d.]+)", log.read_text(errors="replace")) if log.is_file() else None
        return m.group(1) if m else "LIGGGHTS"


def _grids(folder: Path) -> list[str]:
    """The "P by Q by R" of each "MPI processor grid" line of a run's output (one per LIGGGHTS started)."""
    return re.findall(r"(\d+ by \d+ by \d+) MPI processor grid", (folder / OUTPUT_LOG).read_text(errors="replace"))
