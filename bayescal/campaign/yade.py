"""The YADE preset of the command simulator: the seed paper's silo discharged in YADE with its linear "ball"
model, the paper's second workflow.

``[simulator] name = "yade"`` (docs/simulators.md). Each run fills the shipped script ``decks/yade_silo.py.in``
(package data) and runs ``yade -j THREADS -n -x silo.py`` (no GUI, exit when the script ends; Debian's yade
2023.02a) in a scratch folder: the silo of :mod:`bayescal.campaign.silo_preset` (the LIGGGHTS deck's geometry)
with the cylinder and the hopper as YADE facets (``yade.geom.facetCylinder``, ``facetCone``, ``facet_segments``
flat sides each: the polygon's corners are on the circle) and the plug as a ``Wall``; the grains are placed at
random without overlap from the run's seed, settle on the plug for ``settle_s``, and the script writes
``mass.csv`` after the opening, every 1 / ``record_hz``, and ``yade.json`` (its version, the unbalanced-force
ratio at the opening, the grains that fell below the floor), merged into the run's summary.

What each calibrated parameter sets in YADE (Yade documentation, Smilauer et al. 2021, class reference
https://yade-dem.org/doc/yade.wrapper.html; the model is docs/physics.md's "YADE's linear ball model"):

* ``youngs_modulus_pa``: the grains' ``FrictMat.young``. ``Ip2_FrictMat_FrictMat_FrictPhys`` puts two springs
  in series, kn = 2 Ea La Eb Lb / (Ea La + Eb Lb) with each body's length L: the sphere radius for a grain or
  a ``Wall`` (kn = E R between equal grains), twice the grain's radius for a facet (``Ig2_Facet_Sphere_ScGeom``:
  4/3 E R with one material, ``contact.wall_stiffness = "yade_facet"`` in the built-in DEM);
* ``stiffness_ratio``: the grains' ``FrictMat.poisson``, which YADE uses as ks / kn (ks is the same series
  sum with E x poisson in place of E), not a Poisson ratio; ``wall_stiffness_ratio`` the walls' (an option);
* ``friction``: the grain-grain friction coefficient, tan of ``FrictMat.frictionAngle``, so the Coulomb cap
  of ``Law2_ScGeom_FrictPhys_CundallStrack`` is |Fs| <= friction x Fn; ``wall_friction`` the grain-wall one,
  set for that pair by the ``MatchMaker`` of ``Ip2_FrictMat_FrictMat_FrictPhys.frictAngle`` (without it YADE
  takes the smaller angle of the two materials);
* ``density_kg_m3``: the grains' ``FrictMat.density``;
* ``damping``: ``NewtonIntegrator.damping``, the non-viscous (Cundall 1987) damping factor, YADE's 0.2 by default.

The ball model has no dashpot, no restitution and no rolling resistance: ``restitution``, ``rolling_friction``
and their ``wall_`` twins are refused, as parameters and as options (:data:`REFUSED`), and so is
``poisson_ratio`` (YADE's poisson is ks / kn: ``stiffness_ratio``). Derived per run: ``dt_s`` =
``dt_fraction_of_pwave`` x R sqrt(rho / E) (:func:`pwave_time_step_s`, YADE's ``utils.PWaveTimeStep()`` of
equal spheres) and the record-aligned step counts (:meth:`SiloPreset.step_values`).
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Annotated, Any

from bayescal.campaign import silo_preset
from bayescal.campaign.command import CommandSpec, OUTPUT_LOG
from bayescal.campaign.conventions import YADE_BALL
from bayescal.campaign.silo_preset import BOX_BOTTOM_DEPTH_M, SiloOptions, SiloPreset
from dem.schema import Field, Integer, Number, Text, table

SCRIPT = "yade_silo.py.in"  # in bayescal/campaign/decks/
INPUT, RECORD, SUMMARY = "silo.py", "mass.csv", "yade.json"  # names in the run folder (the script's)
INSTALL_HINT = "install YADE (Debian / Ubuntu: apt-get install yade) or set simulator.options.binary"
CALIBRATABLE = ("friction", "wall_friction", "density_kg_m3", "youngs_modulus_pa", "stiffness_ratio", "damping")
_NO_RESTITUTION = ("the YADE ball model (FrictMat, Law2_ScGeom_FrictPhys_CundallStrack) has no restitution: no "
                   "dashpot, energy leaves by sliding and NewtonIntegrator's damping; drop it, or calibrate damping")
_NO_ROLLING = ("the YADE ball model (Law2_ScGeom_FrictPhys_CundallStrack) has no rolling resistance; drop it")
_NOT_POISSON = ("YADE's FrictMat.poisson is the stiffness ratio ks/kn, not a Poisson ratio; name it {}stiffness_ratio")
REFUSED = {"restitution": _NO_RESTITUTION, "wall_restitution": _NO_RESTITUTION,
           "rolling_friction": _NO_ROLLING, "wall_rolling_friction": _NO_ROLLING,
           "poisson_ratio": _NOT_POISSON.format(""), "wall_poisson_ratio": _NOT_POISSON.format("wall_")}


@table
class YadeOptions(SiloOptions):
    """``[simulator.options]`` of ``name = "yade"``: the silo's (:class:`SiloOptions`) and YADE's own; the
    ball model's defaults are YADE's (FrictMat.poisson 0.25, NewtonIntegrator.damping 0.2)."""

    stiffness_ratio: Annotated[Number, Field(gt=0, le=1, description="grains' FrictMat.poisson: ks / kn")] = 0.25
    wall_stiffness_ratio: Annotated[Number, Field(gt=0, le=1, description="walls' FrictMat.poisson: ks / kn")] = 0.25
    damping: Annotated[Number, Field(ge=0, lt=1, description="NewtonIntegrator's non-viscous damping")] = 0.2
    dt_fraction_of_pwave: Annotated[Number, Field(gt=0, le=1, description=(
        "time step / the P-wave step R sqrt(rho / E) (utils.PWaveTimeStep)"))] = 0.5
    facet_segments: Annotated[Integer, Field(ge=12, le=720, description=(
        "flat sides of the facet cylinder and cone"))] = 64
    binary: Annotated[Text, Field(description="the YADE program")] = "yade"


def pwave_time_step_s(radius_m: float, density_kg_m3: float, youngs_modulus_pa: float) -> float:
    """YADE's ``utils.PWaveTimeStep()`` for spheres of one radius and material: R / sqrt(E / rho), the time a
    P-wave takes to cross a radius (Yade documentation, yade.utils.PWaveTimeStep)."""
    return radius_m / math.sqrt(youngs_modulus_pa / density_kg_m3)


def script_text() -> str:
    """The shipped YADE script (a template of :mod:`bayescal.campaign.command`)."""
    return silo_preset.deck_text(SCRIPT)


class YadeSimulator(SiloPreset):
    """The silo preset with the shipped YADE script and the derived values (module docstring)."""

    name = "yade"
    contact_conventions = YADE_BALL
    options_class = YadeOptions
    calibratable = CALIBRATABLE
    refused = REFUSED
    fixed = ("grains", "wall_youngs_modulus_pa", "wall_stiffness_ratio", "facet_segments")
    template_label = "the YADE script"
    install_hint = INSTALL_HINT

    def silo_spec(self, o: YadeOptions, calibrated: list[str]) -> CommandSpec:
        command = (o.binary, "-j", "{threads}", "-n", "-x", INPUT)
        # read_grains 0: the script places the grains itself, at random from the run's seed
        values = {**self.fixed_values(o, calibrated), "floor_z_m": -BOX_BOTTOM_DEPTH_M, "read_grains": 0}
        return CommandSpec(command=command, templates={INPUT: script_text()}, values=values, output=RECORD,
                           fit_fraction=tuple(o.fit_fraction), fit_time_s=o.fit_time_s, summary_file=SUMMARY)

    def run_values(self, params: dict[str, float], seed: int, threads: int) -> dict[str, Any]:
        v = super().run_values(params, seed, threads)
        dt = self.opts.dt_fraction_of_pwave * pwave_time_step_s(v["radius_m"], v["density_kg_m3"], v["youngs_modulus_pa"])
        return {**v, **self.step_values(dt)}

    def version(self, folder: Path, argv: list[str]) -> str:
        m = re.search(r"Welcome to Yade (\S+)", (folder / OUTPUT_LOG).read_text(errors="replace"))
        return f"YADE {m.group(1)}" if m else "YADE"
