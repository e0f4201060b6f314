"""A simulator named by a stored record is never run unseen (docs/trust.md).

A posterior file keeps the experiment it was fitted on, simulator name and options included, and a campaign
store keeps the name of the simulator its runs came from. ``bayescal validate`` and ``bayescal design --refine``
rerun a simulator from such a record; a record someone else edited could name a program of theirs (the command
simulator's ``options.command``, the LIGGGHTS and YADE presets' ``options.binary``) or a module to import
(``"package.module:callable"``, a plug-in's entry point). :func:`stored_simulator` makes the simulator and
refuses, in one line that shows what it would execute, one that runs anything but this package's own code,
unless the user allowed it (``--use-stored-simulator``) or named the simulator and options themselves (an
experiment file they give, ``--simulator``).
"""

from __future__ import annotations

import shlex
from typing import Any, Callable

from bayescal.errors import BayescalError

OWN_PACKAGE = "bayescal"


def _target(spec: str) -> str | None:
    """``"module:attr"`` behind a simulator spec (a registered name's entry point), or None for an unknown name
    (which :func:`bayescal.campaign.runner.resolve_simulator` refuses)."""
    from bayescal.campaign.runner import registered_simulators

    if ":" in spec:
        return spec
    ep = registered_simulators().get(spec)
    return None if ep is None else ep.value


def imported_code(spec: str) -> str | None:
    """The code outside this package that making simulator ``spec`` imports (``"module:attr"``), or None (the
    built-in DEM, bayescal's own callables, an unknown name)."""
    target = _target(spec)
    if target is None or target.split(":", 1)[0].split(".")[0] == OWN_PACKAGE:
        return None
    return target


def stored_simulator(spec: str, experiment: Any, *, source: str, spec_from_record: bool,
                     options_from_record: bool, allowed: bool, hint: str, log: Callable[[str], None]) -> Callable:
    """The simulator ``spec`` made with ``experiment``. What the stored record ``source`` chose (the spec:
    ``spec_from_record``; the options, a command among them: ``options_from_record``) and would execute beyond
    bayescal's own code (a module outside it, a program) is refused in one line that shows it, unless
    ``allowed`` (then logged); ``hint`` says how the user gives the simulator themselves."""
    from bayescal.campaign.command import CommandSimulator
    from bayescal.campaign.runner import resolve_simulator

    def vet(what: str) -> None:
        if not allowed:
            raise BayescalError(f"{source} names the simulator to run: {what}; {hint}, or pass "
                                f"--use-stored-simulator to run the stored one (docs/trust.md)")
        log(f"warning: running the stored simulator: {what}")

    code = imported_code(spec) if spec_from_record else None
    if code:  # judged before anything the record names is imported
        vet(f"{spec!r} imports and calls {code}")
    sim = resolve_simulator(spec, experiment)
    if options_from_record and isinstance(sim, CommandSimulator):
        vet(f"{spec!r} runs the program `{shlex.join(sim.spec.command)}`")
    return sim
