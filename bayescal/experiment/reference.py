"""Regenerate the config reference tables of the docs from the two schemas:

    python -m bayescal.experiment.reference          # rewrite the pages
    python -m bayescal.experiment.reference --check  # exit 1 if a page differs from its schema

Only the text between a page's ``<!-- reference:start -->`` / ``<!-- reference:end -->`` markers is generated
(`dem.schema.reference_markdown`); the prose around them is the page's own. It lives in bayescal, not in
dem, because it documents both files and dem does not import bayescal.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from bayescal.experiment.config import ExperimentFile
from bayescal.experiment.tables import FactorCurve
from dem import atomic
from dem.config import HeapConfig, SiloConfig
from dem.schema import reference_markdown, with_reference

DOCS = Path(__file__).resolve().parents[2] / "docs"
PAGES = {DOCS / "dem-config.md": SiloConfig, DOCS / "experiment-config.md": ExperimentFile}


def heap_section() -> str:
    """The [heap] table of a heap config (dem.heap): its other tables are the silo's, documented above it."""
    sections = reference_markdown(HeapConfig).split("### ")
    return "### " + next(s for s in sections if s.startswith("`[heap]`"))


@dataclasses.dataclass
class _CorrectionTables:
    """A root whose one section is [correction]'s sub-table, for its heading (the loader reads it as a field of
    [correction])."""

    factor_by: FactorCurve | None = None


def experiment_page() -> str:
    """The experiment file's tables, `[correction.factor_by]` right after `[correction]`."""
    text = reference_markdown(ExperimentFile)
    sub = reference_markdown(_CorrectionTables).replace("`[factor_by]`", "`[correction.factor_by]`")
    head, mark, tail = text.partition("### `[discrepancy]`")
    return head + sub + "\n" + mark + tail


def generated() -> dict[Path, str]:
    """Each page's text with its reference tables regenerated from its schema (the DEM page: the silo's tables,
    then the heap test's own; the experiment page: its tables with [correction]'s sub-table)."""
    text = {DOCS / "dem-config.md": reference_markdown(SiloConfig) + heap_section(),
            DOCS / "experiment-config.md": experiment_page()}
    return {page: with_reference(page.read_text(), text[page]) for page in PAGES}


def main(argv: list[str] | None = None) -> int:
    check = "--check" in (sys.argv[1:] if argv is None else argv)
    stale = [page for page, text in generated().items() if page.read_text() != text]
    if check:
        for page in stale:
            print(f"{page}: reference tables differ from the schema; run python -m bayescal.experiment.reference")
        return 1 if stale else 0
    for page, text in generated().items():
        atomic.write_text(page, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
