"""What the silo presets of the command simulator share: the LIGGGHTS deck (:mod:`bayescal.campaign.liggghts`)
and the YADE script (:mod:`bayescal.campaign.yade`) build the same silo from the same options and record the
same observable.

The silo is the seed paper's (docs/physics.md): a cylinder of ``cylinder_diameter_m`` on a conical hopper of
``hopper_half_angle_deg`` from the axis whose outlet of ``outlet_diameter_m`` lies in the plane z = 0, with a
plug over it. Each run places ``grains`` spheres of ``diameter_m`` at random in the fill region (a cylinder
one grain diameter inside the wall, from half a grain above the hopper top up to the height that holds them
at ``fill_packing_fraction``), lets them settle on the plug for ``settle_s``, removes the plug and discharges
for ``discharge_s``, and writes ``mass.csv``: the time since the opening and the mass of the grains whose
centre is above the outlet plane, every 1 / ``record_hz``; the rate is fitted to it like the load-cell files
(:mod:`bayescal.campaign.command`).

Parameters are taken by NAME (:attr:`SiloPreset.calibratable`); a preset may refuse a name its code has no
quantity for, with the reason (:attr:`SiloPreset.refused`), as a parameter and as an option. The template is
filled with validated numbers only: the options (:func:`dem.schema.validate`), the run's parameters (floats),
values derived from them, and the run's seed and threads (integers).
"""

from __future__ import annotations

import math
from importlib.resources import files
from typing import Annotated, Any

from bayescal.experiment.spec import Experiment
from bayescal.campaign.command import CommandSimulator, CommandSpec
from dem.geometry import hopper_height_m
from dem.schema import Field, FractionWindow, Integer, Number, TimeWindow, table

BOX_BOTTOM_DEPTH_M = 0.03  # grains that fall this far below the outlet are out of the run (LIGGGHTS' box floor)


@table
class SiloOptions:
    """``[simulator.options]`` both silo presets take; defaults: ``bench/liggghts/in.silo``'s silo-8k."""

    grains: Annotated[Integer, Field(ge=1, description="grains inserted")] = 8000
    diameter_m: Annotated[Number, Field(gt=0, description="grain diameter")] = 0.003
    cylinder_diameter_m: Annotated[Number, Field(gt=0, description="silo cylinder")] = 0.110
    outlet_diameter_m: Annotated[Number, Field(gt=0, description="outlet, less than the cylinder")] = 0.035
    hopper_half_angle_deg: Annotated[Number, Field(gt=0, lt=90, description="hopper half angle from the axis")] = 60.0
    friction: Annotated[Number, Field(ge=0, description="grain-grain static friction coefficient")] = 0.3
    density_kg_m3: Annotated[Number, Field(gt=0, description="grain density")] = 2500.0
    youngs_modulus_pa: Annotated[Number, Field(gt=0, description="grains' Young's modulus")] = 8.95e8
    wall_friction: Annotated[Number, Field(ge=0, description="grain-wall static friction coefficient")] = 0.25
    wall_youngs_modulus_pa: Annotated[Number, Field(gt=0, description="walls' Young's modulus")] = 2.08e9
    settle_s: Annotated[Number, Field(gt=0, description="settling on the plug")] = 0.2
    discharge_s: Annotated[Number, Field(gt=0, description="discharge after the plug is removed")] = 0.3
    record_hz: Annotated[Number, Field(ge=10, le=1000, description="mass samples per second")] = 50.0
    fill_packing_fraction: Annotated[Number, Field(gt=0, le=0.3, description=(
        "solid share of the fill region (random placement without overlap places fewer grains above about 0.3)"))] = 0.2
    fit_fraction: Annotated[FractionWindow, Field(description="fit where this share of the mass change has happened")] = (0.2, 0.8)
    fit_time_s: Annotated[TimeWindow | None, Field(description="fit over this time window instead")] = None


def deck_text(name: str) -> str:
    """A shipped template, ``bayescal/campaign/decks/NAME`` (package data)."""
    return files("bayescal.campaign").joinpath("decks", name).read_text()


def silo_geometry(o: SiloOptions) -> dict[str, float]:
    """The silo's lengths the templates use (m): the grain radius, the cylinder and outlet radii, the hopper
    height (:func:`dem.geometry.hopper_height_m`), the fill region (module docstring) and ``box_top_m``, one
    grain diameter above it (the top of LIGGGHTS' box and of YADE's cylinder)."""
    r_cyl = 0.5 * o.cylinder_diameter_m
    hopper = hopper_height_m(o.cylinder_diameter_m, o.outlet_diameter_m, o.hopper_half_angle_deg)
    fill_bottom = hopper + 0.5 * o.diameter_m
    fill_radius = r_cyl - o.diameter_m
    solid_m3 = o.grains * math.pi * o.diameter_m ** 3 / 6.0
    fill_top = fill_bottom + solid_m3 / o.fill_packing_fraction / (math.pi * fill_radius ** 2)
    return {"radius_m": 0.5 * o.diameter_m, "cylinder_radius_m": r_cyl, "outlet_radius_m": 0.5 * o.outlet_diameter_m,
            "hopper_height_m": hopper, "fill_radius_m": fill_radius, "fill_bottom_m": fill_bottom,
            "box_top_m": fill_top + o.diameter_m}


class SiloPreset(CommandSimulator):
    """A command simulator with a shipped silo template: the option and name checks, the fixed values and the
    step counts; a preset sets the class attributes and :meth:`silo_spec` (and extends :meth:`run_values`)."""

    options_class: type = SiloOptions
    calibratable: tuple[str, ...] = ()  # the parameter names the template takes
    refused: dict[str, str] = {}  # a name the code has no quantity for -> why, as a parameter or an option
    fixed: tuple[str, ...] = ()  # further options every run's template takes
    template_label = "the template"  # "the LIGGGHTS deck", in messages
    install_hint = ""

    def build_spec(self, experiment: Experiment) -> CommandSpec:
        given = experiment.simulator.options
        for name in given:
            if name in self.refused:
                raise self._error(f"simulator.options.{name}: {self.refused[name]}")
        o = self.options(self.options_class)
        if not o.outlet_diameter_m < o.cylinder_diameter_m:
            raise self._error(f"simulator.options.outlet_diameter_m = {o.outlet_diameter_m:g} is out of range: must be "
                              f"< simulator.options.cylinder_diameter_m = {o.cylinder_diameter_m:g}")
        for name in experiment.names:
            if name in self.refused:
                raise self._error(f"parameters.{name}: {self.refused[name]}")
            if name not in self.calibratable:
                raise self._error(f"parameters.{name}: {self.template_label} has no value {name!r}; name the parameter "
                                  f"after one of {', '.join(self.calibratable)}")
            if name in given:
                raise self._error(f"simulator.options.{name} is not allowed: parameters.{name} calibrates it")
        self.opts = o
        return self.silo_spec(o, experiment.names)

    def silo_spec(self, o: Any, calibrated: list[str]) -> CommandSpec:
        """The run spec of the preset from its validated options."""
        raise NotImplementedError

    def fixed_values(self, o: Any, calibrated: list[str]) -> dict[str, Any]:
        """The template's values that do not change from run to run: the values not calibrated, the
        options of :attr:`fixed`, the geometry (:func:`silo_geometry`)."""
        values = {k: getattr(o, k) for k in (*self.calibratable, *self.fixed) if k not in calibrated}
        return {**values, **silo_geometry(o)}

    def step_values(self, dt_s: float) -> dict[str, Any]:
        """The time step and the step counts at ``dt_s``: ``record_steps`` = round(1 / (record_hz dt)), the
        settle and discharge steps rounded up to whole record periods, so that the samples fall at exact
        multiples of the record period after the opening."""
        o = self.opts
        record = max(1, round(1.0 / (o.record_hz * dt_s)))
        return {"dt_s": dt_s, "record_steps": record,
                "settle_steps": record * math.ceil(o.settle_s / (dt_s * record)),
                "discharge_steps": record * math.ceil(o.discharge_s / (dt_s * record))}

    def missing_program(self, program: str) -> str:
        return f"simulator.options.binary: {program!r} not found on PATH; {self.install_hint}"
