"""The run list of a code-to-code agreement study (studies.agreement with LIGGGHTS, studies.agreement_heap,
studies.agreement_yade): one run per (series, set, code, seed), named ``<series>-<set>-<code>-s<seed>`` and made
in the study's runs/ folder.

A study.toml has ``[sets.NAME]`` tables and ``[series.NAME]`` tables naming their ``sets``, with ``seeds`` (one
list for both codes) and optionally ``extra_seeds = { SET = [...] }`` (more seeds for one set of the series).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class CodeRun:
    name: str
    series: str
    set_name: str
    code: str
    seed: int
    replicate: int  # the seed's place in its list: replicate k of every set and code starts together
    runs_dir: Path

    @property
    def folder(self) -> Path:
        return self.runs_dir / self.name


def read_study(path: Path) -> dict:
    """study.toml, with every series' set names checked against its [sets.*] tables (a one-line SystemExit)."""
    with open(path, "rb") as fh:
        doc = tomllib.load(fh)
    for series, spec in doc["series"].items():
        for set_name in spec.get("extra_seeds", {}):
            if set_name not in spec["sets"]:
                raise SystemExit(f"{path.name}: series.{series}.extra_seeds names {set_name!r}, not one of its sets")
        for set_name in spec["sets"]:
            if set_name not in doc["sets"]:
                raise SystemExit(f"{path.name}: series.{series}.sets names {set_name!r}, not a [sets.*] table")
    return doc


def code_runs(doc: dict, codes: tuple[str, ...], runs_dir: Path) -> list[CodeRun]:
    """Every (series, set, seed, code) of a study whose codes share one seed list per series (plus the set's
    extra seeds), in file order."""
    runs = []
    for series, spec in doc["series"].items():
        for set_name in spec["sets"]:
            for k, seed in enumerate(spec["seeds"] + spec.get("extra_seeds", {}).get(set_name, [])):
                for code in codes:
                    runs.append(CodeRun(f"{series}-{set_name}-{code}-s{seed}", series, set_name, code, int(seed), k,
                                        runs_dir))
    return runs
