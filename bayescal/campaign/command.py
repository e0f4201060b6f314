"""A simulator that runs a command: input templates filled per run, a command line, a mass-time CSV read back.

``[simulator] name = "command"`` (docs/simulators.md) drives any code that reads input files and writes the mass
of the grains above the outlet (or discharged) against time: YADE, LIGGGHTS (:mod:`bayescal.campaign.liggghts`
is a preset of this class), a script of your own. Per run, :class:`CommandSimulator`

1. makes a fresh scratch folder (``tempfile.mkdtemp`` under ``$TMPDIR``);
2. writes each template into it with its ``{name}`` placeholders filled (:meth:`str.format_map`; a literal
   brace is written twice) from, in this order, ``options.values``, the run's parameters (by their NAMEs),
   ``{seed}`` and ``{threads}``; the command's arguments are filled the same way;
3. runs the command there in its own process group, stopped after ``[simulator] timeout_s``
   (default :data:`DEFAULT_TIMEOUT_S`), its stdout and stderr going to ``output.txt``;
4. reads ``options.output``, a CSV of time and mass whose header names the units (``time_s,mass_kg``; the
   reader of the load-cell files, :func:`bayescal.experiment.measurement_files.read_record`), and fits the
   rate with :func:`bayescal.experiment.measurement_files.fit_repeat` -- the magnitude of the least-squares
   slope of mass against time over ``fit_fraction`` of the record's mass change (default 20-80 %, as for the
   measured repeats) or over ``fit_time_s``, with the slope's standard error (:func:`dem.analysis.emptying_rate`);
5. merges ``options.summary_file`` (a JSON object the command may write, e.g. other observables) into the
   run's summary, and deletes the folder. A failed run keeps its folder and names it in its reason.

Templates are read when the simulator is made, so every run of a campaign fills the same text; each run's
summary records their SHA-256. The options are part of the campaign's config hash, the templates' contents
are not: a changed template wants a new campaign.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import string
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from typing import Annotated, Any

from bayescal.errors import BayescalError, SimulatorError
from bayescal.experiment.spec import Experiment
from bayescal.experiment.measurement_files import fit_repeat, read_record
from bayescal.campaign.runner import RunOutcome
from dem import schema
from dem.schema import Field, FractionWindow, Integer, Number, Text, TimeWindow, table

DEFAULT_TIMEOUT_S = 3600.0  # one run's limit without [simulator] timeout_s
OUTPUT_LOG = "output.txt"  # the command's stdout and stderr, in the run folder
RESERVED = ("seed", "threads")  # placeholders every run fills; no parameter or value may take these names


@table
class CommandOptions:
    """``[simulator.options]`` of ``name = "command"``."""

    command: Annotated[list[Text], Field(min_length=1, description=(
        "the command line, one string per argument, filled like the templates"))]
    templates: Annotated[dict[str, Text], Field(description=(
        "file name in the run folder -> template file (relative to simulator.base_dir)"))] = field(default_factory=dict)
    values: Annotated[dict[str, Integer | Number | Text], Field(description=(
        "placeholder values besides the parameters, seed and threads"))] = field(default_factory=dict)
    output: Annotated[Text, Field(description="the CSV of time, mass the command writes in the run folder")] = "mass.csv"
    summary_file: Annotated[Text | None, Field(description=(
        "a JSON object the command writes in the run folder, merged into the run's summary"))] = None
    fit_fraction: Annotated[FractionWindow, Field(description="fit where this share of the mass change has happened")] = (0.2, 0.8)
    fit_time_s: Annotated[TimeWindow | None, Field(description="fit over this time window instead")] = None
    version: Annotated[Text | None, Field(description="the code and version recorded with each run; unset: the program")] = None


@dataclass(frozen=True)
class CommandSpec:
    """Everything one run needs, read once (templates included) so that it travels to worker processes."""

    command: tuple[str, ...]
    templates: dict[str, str]  # run-folder file name -> template text
    values: dict[str, Any]  # fixed placeholder values
    output: str
    fit_fraction: tuple[float, float] = (0.2, 0.8)
    fit_time_s: tuple[float, float] | None = None
    files: dict[str, str] = field(default_factory=dict)  # written verbatim into every run folder
    summary_file: str | None = None
    version: str | None = None


class _Missing(dict):
    """format_map's mapping: an unknown placeholder raises with its name."""

    def __missing__(self, key: str) -> Any:
        raise KeyError(key)


def fill(text: str, values: dict[str, Any], where: str) -> str:
    """``text`` with its ``{name}`` placeholders filled, or a one-line :class:`SimulatorError` naming ``where``,
    the placeholder and its line."""
    try:
        return text.format_map(_Missing(values))
    except KeyError as e:
        key = e.args[0]
        line = next((i for i, ln in enumerate(text.splitlines(), 1) if "{" + str(key) in ln), "?")
        raise SimulatorError(f"{where}: unknown placeholder {{{key}}} (line {line}); known: "
                             f"{', '.join(sorted(values))} (a literal brace is written {{{{ or }}}})") from None
    except (ValueError, IndexError, AttributeError) as e:  # a stray brace, {} or {0}, {a.b}
        raise SimulatorError(f"{where}: not a valid template ({e}); placeholders are {{name}}, a literal brace is "
                             "written {{ or }}") from None


def escapes_run_folder(path: str, plain: bool) -> str | None:
    """Why ``path`` would not name a file inside the run folder (None: it does); ``plain``: a bare file name,
    no folder part (a template's name)."""
    if not path:
        return "is empty"
    if PurePath(path).is_absolute():
        return "is an absolute path"
    if ".." in path.replace("\\", "/").split("/"):
        return "goes up with '..'"
    if plain and ("/" in path or "\\" in path):
        return "has a folder part ('/')"
    return None


def placeholders(text: str) -> set[str]:
    """The names of the ``{name}`` placeholders of a template (those :func:`fill` can parse)."""
    try:
        return {name for _, name, _, _ in string.Formatter().parse(text) if name}
    except ValueError:
        return set()


class CommandSimulator:
    """Runs a command per run (module docstring); made from an experiment whose ``[simulator.options]`` are
    :class:`CommandOptions`. Subclasses (the LIGGGHTS preset) override :meth:`build_spec`,
    :meth:`run_values` and :meth:`record_problem`."""

    name = "command"

    def __init__(self, experiment: Experiment):
        self.experiment = experiment
        self.timeout_s = float(experiment.simulator.timeout_s or DEFAULT_TIMEOUT_S)
        self.spec = self.build_spec(experiment)
        self._check_names()

    # ---- set-up --------------------------------------------------------------------------------------
    def _path(self, text: str, where: str) -> Path:
        p = Path(text)
        if not p.is_absolute():
            base = self.experiment.simulator.base_dir
            if base is None:
                raise self._error(f"{where}: relative path {text!r} but no folder to resolve it (set simulator.base_dir)")
            p = Path(base) / p
        return p

    def _error(self, msg: str) -> SimulatorError:
        src = self.experiment.source
        return SimulatorError(f"{src}: {msg}" if src else msg)

    def build_spec(self, experiment: Experiment) -> CommandSpec:
        """The run spec from ``[simulator.options]`` (:class:`CommandOptions`); the templates are read here."""
        o = self.options(CommandOptions)
        texts = {}
        for name, template in o.templates.items():
            where = f"simulator.options.templates.{name}"
            p = self._path(template, where)
            try:
                texts[name] = p.read_text()
            except (OSError, UnicodeDecodeError) as e:
                raise self._error(f"{where}: cannot read the template {p}: {getattr(e, 'strerror', None) or e}") from None
        return CommandSpec(command=tuple(o.command), templates=texts, values=dict(o.values), output=o.output,
                           fit_fraction=tuple(o.fit_fraction), fit_time_s=o.fit_time_s,
                           summary_file=o.summary_file, version=o.version)

    def options(self, schema_cls: type) -> Any:
        """``[simulator.options]`` validated as ``schema_cls`` (one-line errors naming the dotted option)."""
        try:
            return schema.validate(schema_cls, self.experiment.simulator.options, SimulatorError, at=("simulator", "options"))
        except SimulatorError as e:
            raise self._error(str(e)) from None

    def _check_names(self) -> None:
        spec = self.spec
        for key, path, plain in ([(f"simulator.options.templates.{n}", n, True) for n in spec.templates]
                                 + [("simulator.options.output", spec.output, False),
                                    ("simulator.options.summary_file", spec.summary_file, False)]):
            why = None if path is None else escapes_run_folder(path, plain)
            if why:
                raise self._error(f"{key}: {path!r} {why}: every file a run writes or reads stays in its run folder; "
                                  + ("give a plain file name" if plain else "give a path relative to the run folder"))
        for name in self.experiment.names:
            if name in RESERVED:
                raise self._error(f"parameters.{name}: the name {name!r} is a placeholder every run fills; rename the parameter")
            if name in self.spec.values:
                raise self._error(f"simulator.options.values.{name} is not allowed: parameters.{name} calibrates it")
        for name in RESERVED:
            if name in self.spec.values:
                raise self._error(f"simulator.options.values.{name} is not allowed: every run fills {{{name}}} itself")

    def check(self) -> None:
        """Before any run: the experiment measures a rate (what a command's mass-time output gives), the program
        is on PATH, every template and the command fill at the box's low corner, and every parameter is a
        placeholder somewhere (else the runs would not depend on it)."""
        exp = self.experiment
        if exp.measurement.quantity != "rate":
            raise self._error(f"measurement.quantity = {exp.measurement.quantity!r}: the {self.name} simulator gives "
                              f"a discharge rate (the slope of its mass-time output), not that; measure the rate, or "
                              f"use the built-in DEM (a [heap] model for a heap angle) or a Python simulator")
        values = self.run_values(dict(zip(exp.names, map(float, exp.lows))), 0, 1)
        try:
            argv = self.argv(values)
            for name, text in self.spec.templates.items():
                fill(text, values, f"simulator.options.templates.{name}")
        except SimulatorError as e:  # named after the experiment file here, before any run
            raise self._error(str(e)) from None
        if shutil.which(argv[0]) is None:
            raise self._error(self.missing_program(argv[0]))
        used = set().union(*map(placeholders, self.spec.templates.values()))
        for arg in self.spec.command:
            used |= placeholders(arg)
        for name in exp.names:
            if name not in used:
                raise self._error(f"parameters.{name} is no placeholder of the templates or the command: the runs would "
                                  f"not depend on it; use {{{name}}} in a template or drop the parameter")

    def missing_program(self, program: str) -> str:
        """The message for a program that is not on PATH."""
        return f"simulator.options.command: program {program!r} not found on PATH; install it or give its full path"

    # ---- one run -------------------------------------------------------------------------------------
    def run_values(self, params: dict[str, float], seed: int, threads: int) -> dict[str, Any]:
        """The placeholder values of one run: the fixed values, the parameters, seed and threads."""
        return {**self.spec.values, **{k: float(v) for k, v in params.items()}, "seed": int(seed), "threads": int(threads)}

    def argv(self, values: dict[str, Any]) -> list[str]:
        """The command line of one run, filled."""
        return [fill(a, values, "simulator.options.command") for a in self.spec.command]

    def record_problem(self, folder: Path, values: dict[str, Any]) -> str | None:
        """Why a run whose record parsed is still not valid (None: it is), from its folder; the base class
        takes any."""
        return None

    def version(self, folder: Path, argv: list[str]) -> str:
        return self.spec.version or Path(argv[0]).name

    def __call__(self, params: dict[str, float], seed: int, threads: int = 1) -> RunOutcome:
        t0 = time.perf_counter()
        values = self.run_values(params, seed, threads)
        folder = Path(tempfile.mkdtemp(prefix=f"bayescal-{self.name}-"))
        try:
            out = self._run(folder, values, threads)
        except BaseException:  # an interrupted campaign leaves no scratch folder behind
            shutil.rmtree(folder, ignore_errors=True)
            raise
        out.wall_s = time.perf_counter() - t0
        if out.status == "ok":
            shutil.rmtree(folder, ignore_errors=True)
        else:
            out.reason = f"{out.reason}; run folder kept: {folder}"
        return out

    def _run(self, folder: Path, values: dict[str, Any], threads: int) -> RunOutcome:
        spec = self.spec
        for name, text in spec.files.items():
            (folder / name).write_text(text)
        for name, text in spec.templates.items():
            (folder / name).write_text(fill(text, values, f"simulator.options.templates.{name}"))
        argv = self.argv(values)
        failure = self._execute(argv, folder, threads)
        if failure:
            return RunOutcome(status="failed", reason=failure)
        try:
            t, m = read_record(folder / spec.output, where="simulator.options.output", label=spec.output)
            fit = fit_repeat(folder / spec.output, t, m, spec.fit_fraction, spec.fit_time_s,
                             where="simulator.options.output", label=spec.output)
            summary = self._summary_file(folder)
        except BayescalError as e:
            return RunOutcome(status="failed", reason=str(e))
        problem = self.record_problem(folder, values)
        if problem:
            return RunOutcome(status="failed", reason=problem)
        summary["simulator"] = {
            "name": self.name, "command": argv, "values": values,
            "templates_sha256": {n: hashlib.sha256(x.encode()).hexdigest() for n, x in spec.templates.items()},
            "fit": {"window": fit.window, "t_start_s": fit.t_start_s, "t_end_s": fit.t_end_s, "n_points": fit.n_points},
        }
        return RunOutcome(status="ok", rate_kg_s=fit.rate_kg_s, rate_stderr_kg_s=fit.stderr_kg_s, times_s=t,
                          mass_kg=m, dem_version=self.version(folder, argv), summary=summary)

    def _execute(self, argv: list[str], folder: Path, threads: int) -> str | None:
        """Run the command in ``folder``; None, or why it failed (one line)."""
        env = {**os.environ, "OMP_NUM_THREADS": str(threads)}  # an OpenMP code keeps to the run's cores
        with open(folder / OUTPUT_LOG, "wb") as log:
            try:
                # a process group of its own: a timeout or an interruption stops mpirun's children too
                proc = subprocess.Popen(argv, cwd=folder, stdout=log, stderr=subprocess.STDOUT, env=env,
                                        start_new_session=True)
            except OSError as e:
                return f"cannot start {argv[0]!r}: {e.strerror}"
            try:
                rc = proc.wait(timeout=self.timeout_s)
            except subprocess.TimeoutExpired:
                _kill(proc)
                return f"{Path(argv[0]).name} ran past the timeout of {self.timeout_s:g} s (raise [simulator] timeout_s)"
            except BaseException:
                _kill(proc)
                raise
        if rc != 0:
            return f"{Path(argv[0]).name} exited with status {rc}: {_last_line(folder / OUTPUT_LOG)}"
        return None

    def _summary_file(self, folder: Path) -> dict:
        if self.spec.summary_file is None:
            return {}
        p = folder / self.spec.summary_file
        try:
            doc = json.loads(p.read_text())
        except (OSError, ValueError) as e:
            raise BayescalError(f"simulator.options.summary_file: {self.spec.summary_file}: cannot read a JSON "
                                f"object ({getattr(e, 'strerror', None) or e})") from None
        if not isinstance(doc, dict):
            raise BayescalError(f"simulator.options.summary_file: {self.spec.summary_file}: not a JSON object")
        return doc


def _kill(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


def _last_line(path: Path) -> str:
    """The line of a command's output that says most about a failure: its last ERROR line, else its last line
    with a letter in it (not a ----- rule)."""
    lines = [ln.strip() for ln in path.read_text(errors="replace").splitlines() if any(c.isalpha() for c in ln)]
    errors = [ln for ln in lines if ln.upper().startswith("ERROR")]
    return (errors or lines or ["(no output)"])[-1][:300]
