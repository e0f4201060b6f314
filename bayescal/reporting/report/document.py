"""The report's document model (Inline, Lit, Heading, Para, Bullets, Note, Table, Figure, Pre), rendered twice:
:func:`render_html` (one self-contained page, figures embedded, the style sheet :data:`CSS` inline) and
:func:`render_markdown` (figures copied beside it); and the formatting helpers the sections write numbers with
(:func:`fmt`, :func:`given`, :func:`pct`, :func:`label_inline`, :func:`unit_text`)."""

from __future__ import annotations

import base64
import html
import math
import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import quote

from dem import atomic

from bayescal import __version__


_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_IMAGE_MIME = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".svg": "image/svg+xml"}


# =================================================================================================
# A small document model, rendered twice (HTML and Markdown)
# =================================================================================================
class Inline:
    """A piece of text already rendered for both outputs (e.g. a parameter label with a subscript)."""

    def __init__(self, html_text: str, md_text: str | None = None, plain: str | None = None):
        self.html = html_text
        self.md = html_text if md_text is None else md_text
        self.plain = plain if plain is not None else re.sub(r"<[^>]+>", "", html.unescape(self.md))

    def __str__(self) -> str:
        return self.plain


class Lit(str):
    """Literal text from data (paths, descriptions, commands): escaped in both outputs, no markup."""


Piece = str | Inline
Parts = Piece | list


def _as_list(parts: Parts) -> list:
    return list(parts) if isinstance(parts, (list, tuple)) else [parts]


_MD_SPECIAL = re.compile(r"([\\`*_\[\]<>|#])")


def _md_escape(s: str) -> str:
    return _MD_SPECIAL.sub(r"\\\1", s)


def _markup_html(s: str) -> str:
    """Authored text: escape, then `code` and **strong**."""
    out = []
    for k, chunk in enumerate(re.split(r"(`[^`]+`)", s)):
        if k % 2:
            out.append(f"<code>{html.escape(chunk[1:-1])}</code>")
        else:
            e = html.escape(chunk, quote=False)
            out.append(re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", e))
    return "".join(out)


def _html(parts: Parts) -> str:
    out = []
    for p in _as_list(parts):
        if isinstance(p, Inline):
            out.append(p.html)
        elif isinstance(p, Lit):
            out.append(html.escape(str(p), quote=False))
        else:
            out.append(_markup_html(str(p)))
    return "".join(out)


def _md(parts: Parts, in_table: bool = False) -> str:
    out = []
    for p in _as_list(parts):
        if isinstance(p, Inline):
            s = p.md
        elif isinstance(p, Lit):
            s = _md_escape(str(p))
        else:
            s = str(p)  # authored: `code` and **strong** are Markdown already
        if in_table:
            s = s.replace("\n", " ")
            if not isinstance(p, Lit):
                s = s.replace("|", "\\|")
        out.append(s)
    return "".join(out)


def _plain(parts: Parts) -> str:
    return "".join(p.plain if isinstance(p, Inline) else str(p).replace("**", "").replace("`", "")
                   for p in _as_list(parts))


@dataclass
class Heading:
    level: int
    text: Parts
    anchor: str = ""


@dataclass
class Para:
    text: Parts
    cls: str = ""


@dataclass
class Bullets:
    items: list


@dataclass
class Note:
    """A highlighted box: kind 'info', 'warn', 'missing' (a part that was not run) or 'ok'."""

    text: Parts
    kind: str = "info"


@dataclass
class Table:
    header: list
    rows: list
    caption: Parts = ""
    align: str = ""  # one of l / r / c per column; default: numbers right
    collapsed: bool = False  # HTML: inside a closed <details>
    summary: str = ""


@dataclass
class Figure:
    path: Path | None
    caption: Parts
    key: str


@dataclass
class Pre:
    text: str


Block = Heading | Para | Bullets | Note | Table | Figure | Pre


_NUMERIC = re.compile(r"^[\s+\-−–]*[\d.,]+(e[+\-]?\d+)?\s*(%|±.*)?$", re.I)


def _looks_numeric(cell: Any) -> bool:
    return _NUMERIC.match(_plain(cell)) is not None


def _aligns(t: Table) -> list[str]:
    n = len(t.header)
    if t.align:
        return list(t.align.ljust(n, "l"))
    out = []
    for j in range(n):
        col = [r[j] for r in t.rows if j < len(r) and _plain(r[j]) not in ("", "–", "—")]
        out.append("r" if col and all(_looks_numeric(c) for c in col) else "l")
    return out


# ---- HTML ----------------------------------------------------------------------------------------
CSS = """
:root { --ink: #1d2430; --muted: #5b6472; --rule: #d9dde3; --soft: #f4f6f8; --accent: #1f4e9c;
        --ok: #1d7a46; --warn: #a65c00; --bad: #b42318; }
* { box-sizing: border-box; }
html { font-size: 16px; }
body { margin: 0; color: var(--ink); background: #fff;
       font-family: "Iowan Old Style", "Palatino Linotype", Palatino, Georgia, "DejaVu Serif", serif;
       line-height: 1.55; }
main { max-width: 62rem; margin: 0 auto; padding: 2.5rem 1.5rem 4rem; }
h1, h2, h3, .sans, table, figcaption, nav, .note, .meta, .verdict {
       font-family: "Helvetica Neue", Arial, "Liberation Sans", "DejaVu Sans", sans-serif; }
h1 { font-size: 1.85rem; margin: 0 0 .3rem; letter-spacing: -.01em; }
h2 { font-size: 1.3rem; margin: 2.6rem 0 .6rem; padding-bottom: .25rem; border-bottom: 2px solid var(--ink); }
h3 { font-size: 1.05rem; margin: 1.6rem 0 .4rem; color: var(--accent); }
p { margin: .5rem 0 .8rem; }
code { font-family: "DejaVu Sans Mono", Menlo, Consolas, monospace; font-size: .86em; background: var(--soft);
       padding: .05rem .25rem; border-radius: 3px; }
pre { font-family: "DejaVu Sans Mono", Menlo, Consolas, monospace; font-size: .8rem; background: var(--soft);
      padding: .7rem .9rem; overflow-x: auto; border-radius: 4px; }
.meta { color: var(--muted); font-size: .88rem; margin: 0 0 1.2rem; }
nav { font-size: .88rem; background: var(--soft); padding: .7rem 1rem; border-radius: 6px; margin: 1rem 0 1.6rem; }
nav ol { margin: .2rem 0; padding-left: 1.3rem; columns: 2; }
nav a { color: var(--accent); text-decoration: none; }
table { border-collapse: collapse; font-size: .84rem; margin: .6rem 0 1.2rem; width: auto; max-width: 100%;
        font-variant-numeric: tabular-nums; }
.tablewrap { overflow-x: auto; }
.tcap { font-family: "Helvetica Neue", Arial, "Liberation Sans", "DejaVu Sans", sans-serif; font-size: .84rem;
        color: var(--muted); margin: 1rem 0 .3rem; max-width: 52rem; }
.tablewrap > table { margin-top: 0; }
th, td { padding: .28rem .6rem; border-bottom: 1px solid var(--rule); vertical-align: top; white-space: nowrap; }
td.wrap { white-space: normal; min-width: 14rem; }
thead th { border-bottom: 1.5px solid var(--ink); text-align: left; font-weight: 600; white-space: nowrap; }
tbody tr:last-child td { border-bottom: 1.5px solid var(--ink); }
td.r, th.r { text-align: right; } td.c, th.c { text-align: center; }
details { margin: .4rem 0 1rem; } summary { cursor: pointer; font-size: .88rem; color: var(--accent);
          font-family: "Helvetica Neue", Arial, "Liberation Sans", sans-serif; }
figure { margin: 1.2rem 0 1.8rem; text-align: center; }
figure img { max-width: 100%; height: auto; border: 1px solid var(--rule); border-radius: 3px; }
figcaption { font-size: .84rem; color: var(--muted); text-align: left; margin: .45rem auto 0; max-width: 52rem; }
figcaption b { color: var(--ink); }
.note { font-size: .9rem; border-left: 4px solid var(--accent); background: var(--soft); padding: .55rem .9rem;
        margin: .8rem 0 1rem; border-radius: 0 4px 4px 0; }
.note.warn { border-color: var(--warn); background: #fff6e8; }
.note.missing { border-color: #8a8a8a; background: #f5f5f5; color: #3c3c3c; }
.note.ok { border-color: var(--ok); background: #eef8f1; }
.glance { border: 1px solid var(--rule); border-radius: 6px; padding: .4rem 1.2rem .6rem; margin: 1rem 0; }
.glance ul { margin: .3rem 0; padding-left: 1.2rem; }
.verdict { display: inline-block; font-size: .74rem; font-weight: 600; padding: .05rem .45rem; border-radius: 999px;
           text-transform: uppercase; letter-spacing: .03em; vertical-align: .08em; }
.verdict.determined { background: #dcf2e4; color: var(--ok); }
.verdict.partly { background: #fdecd2; color: var(--warn); }
.verdict.open { background: #eceef1; color: #4a5260; }
footer { margin-top: 3rem; font-size: .8rem; color: var(--muted); border-top: 1px solid var(--rule); padding-top: .6rem;
         font-family: "Helvetica Neue", Arial, "Liberation Sans", sans-serif; }
@media print { main { max-width: none; padding: 0; } nav { display: none; } h2 { break-after: avoid; }
               figure, table { break-inside: avoid; } details { display: block; } }
"""


def _image_data_uri(path: Path) -> str | None:
    try:
        data = path.read_bytes()
    except OSError:
        return None
    mime = _IMAGE_MIME.get(path.suffix.lower())
    if mime is None or (mime == "image/png" and not data.startswith(_PNG_MAGIC)) or not data:
        return None
    return f"data:{mime};base64," + base64.b64encode(data).decode("ascii")


def png_display_width(path: Path, css_dpi: float = 110.0) -> int | None:
    """Display width (CSS px) of a PNG from its pixel width and the dpi in its pHYs chunk: figures keep their
    physical proportions instead of all filling the column. None when the file says nothing."""
    try:
        with open(path, "rb") as fh:
            data = fh.read(1 << 16)
    except OSError:
        return None
    if not data.startswith(_PNG_MAGIC) or len(data) < 33:
        return None
    width = int.from_bytes(data[16:20], "big")
    pos = 8
    while pos + 12 <= len(data):
        n = int.from_bytes(data[pos : pos + 4], "big")
        kind = data[pos + 4 : pos + 8]
        if kind == b"pHYs" and n >= 9 and pos + 17 <= len(data):
            ppu = int.from_bytes(data[pos + 8 : pos + 12], "big")
            unit = data[pos + 16]
            if unit == 1 and ppu > 0:
                return max(1, round(width * css_dpi / (ppu * 0.0254)))
            return None
        if kind in (b"IDAT", b"IEND"):
            return None
        pos += 12 + n
    return None


def _cell_html(c: Any, tag: str, a: str) -> str:
    cls = [a] if a in ("r", "c") else []
    if tag == "td" and len(_plain(c)) > 40:
        cls.append("wrap")
    attr = f' class="{" ".join(cls)}"' if cls else ""
    return f"<{tag}{attr}>{_html(c) if not isinstance(c, str) or isinstance(c, Lit) else _html(Lit(c))}</{tag}>"


def render_html(title: str, subtitle: Parts, blocks: list[Block]) -> str:
    toc = [(b.anchor, _html(b.text)) for b in blocks if isinstance(b, Heading) and b.level == 2 and b.anchor]
    body = []
    fig_no = 0
    for b in blocks:
        if isinstance(b, Heading):
            anchor = f' id="{html.escape(b.anchor)}"' if b.anchor else ""
            body.append(f"<h{b.level}{anchor}>{_html(b.text)}</h{b.level}>")
        elif isinstance(b, Para):
            cls = f' class="{b.cls}"' if b.cls else ""
            body.append(f"<p{cls}>{_html(b.text)}</p>")
        elif isinstance(b, Bullets):
            body.append("<ul>" + "".join(f"<li>{_html(i)}</li>" for i in b.items) + "</ul>")
        elif isinstance(b, Note):
            body.append(f'<div class="note {b.kind}">{_html(b.text)}</div>')
        elif isinstance(b, Pre):
            body.append(f"<pre>{html.escape(b.text)}</pre>")
        elif isinstance(b, Table):
            al = _aligns(b)
            cap = f'<p class="tcap">{_html(b.caption)}</p>' if b.caption else ""
            head = "".join(_cell_html(h, "th", al[j]) for j, h in enumerate(b.header))
            rows = "".join("<tr>" + "".join(_cell_html(c, "td", al[j] if j < len(al) else "l")
                                            for j, c in enumerate(r)) + "</tr>" for r in b.rows)
            t = f'<div class="tablewrap">{cap}<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table></div>'
            if b.collapsed:
                t = f"<details><summary>{html.escape(b.summary or 'show table')}</summary>{t}</details>"
            body.append(t)
        elif isinstance(b, Figure):
            uri = _image_data_uri(b.path) if b.path is not None else None
            if uri is None:
                body.append(f'<div class="note missing">Figure not available: {html.escape(str(b.path))}</div>')
                continue
            fig_no += 1
            alt = html.escape(_alt(b.caption), quote=True)
            w = png_display_width(b.path) if b.path.suffix.lower() == ".png" else None
            size = f' width="{w}"' if w else ""
            body.append(f'<figure id="fig-{html.escape(b.key)}"><img src="{uri}"{size} alt="{alt}">'
                        f"<figcaption><b>Figure {fig_no}.</b> {_html(b.caption)}</figcaption></figure>")
    nav = ""
    if toc:
        nav = ("<nav><strong>Contents</strong><ol>" + "".join(f'<li><a href="#{html.escape(a)}">{t}</a></li>'
                                                             for a, t in toc) + "</ol></nav>")
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
            f"<meta name=\"generator\" content=\"bayescal {html.escape(__version__)}\">\n"
            f"<title>{html.escape(title)}</title>\n<style>{CSS}</style>\n</head>\n<body>\n<main>\n"
            f"<h1>{html.escape(title)}</h1>\n<p class=\"meta\">{_html(subtitle)}</p>\n{nav}\n"
            + "\n".join(body)
            + f"\n<footer>Written by bayescal {html.escape(__version__)}. This page is self-contained: figures are "
              "embedded, nothing is fetched.</footer>\n</main>\n</body>\n</html>\n")


# ---- Markdown ------------------------------------------------------------------------------------
def render_markdown(title: str, subtitle: Parts, blocks: list[Block], md_path: Path,
                    files_dir: Path) -> tuple[str, list[Path]]:
    """The Markdown twin; figures are copied into ``files_dir`` and linked relative to ``md_path``."""
    files_dir.mkdir(parents=True, exist_ok=True)
    for old in files_dir.glob("fig[0-9][0-9]_*"):  # figures of an earlier report of the same name
        old.unlink()
    rel_dir = Path(files_dir.name) if files_dir.parent.resolve() == md_path.parent.resolve() else files_dir
    out = [f"# {title}", "", f"_{_md(subtitle)}_", ""]
    copied: list[Path] = []
    fig_no = 0
    for b in blocks:
        if isinstance(b, Heading):
            out += ["#" * b.level + " " + _md(b.text), ""]
        elif isinstance(b, Para):
            out += [_md(b.text), ""]
        elif isinstance(b, Bullets):
            out += [f"- {_md(i)}" for i in b.items] + [""]
        elif isinstance(b, Note):
            label = {"warn": "**Warning.** ", "missing": "**Not run.** "}.get(b.kind, "")
            body = _md(b.text)
            if b.kind == "missing" and body.lower().startswith("not run"):
                label = ""
            out += ["> " + label + body.replace("\n", "\n> "), ""]
        elif isinstance(b, Pre):
            out += ["```", b.text, "```", ""]
        elif isinstance(b, Table):
            al = _aligns(b)
            if b.caption:
                out += [f"*{_md(b.caption)}*", ""]
            out.append("| " + " | ".join(_md(h if not isinstance(h, str) or isinstance(h, Lit) else Lit(h), True)
                                         for h in b.header) + " |")
            out.append("|" + "|".join({"r": "---:", "c": ":---:"}.get(a, "---") for a in al) + "|")
            for r in b.rows:
                out.append("| " + " | ".join(_md(c if not isinstance(c, str) or isinstance(c, Lit) else Lit(c), True)
                                             for c in r) + " |")
            out.append("")
        elif isinstance(b, Figure):
            if b.path is None or _image_data_uri(b.path) is None:
                out += [f"> Figure not available: {_md_escape(str(b.path))}", ""]
                continue
            fig_no += 1
            dest = files_dir / f"fig{fig_no:02d}_{re.sub(r'[^A-Za-z0-9_.-]', '_', b.key)}{b.path.suffix.lower()}"
            with atomic.atomic_path(dest) as tmp:
                shutil.copyfile(b.path, tmp)
            copied.append(dest)
            alt = _md_escape(_alt(b.caption))
            out += [f"![{alt}]({quote((rel_dir / dest.name).as_posix())})", "",
                    f"*Figure {fig_no}.* {_md(b.caption)}", ""]
    out += ["---", "", f"Written by bayescal {__version__}. The HTML twin of this file embeds every figure.", ""]
    return "\n".join(out), copied


# =================================================================================================
# Formatting helpers
# =================================================================================================
def fmt(v: Any, sig: int = 3) -> str:
    """A number to ``sig`` significant digits (no exponent between 1e-3 and 1e5); '–' for missing."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        return "–"
    if not math.isfinite(x):
        return "–"
    if x == 0:
        return "0"
    a = abs(x)
    if a >= 1e5 or a < 1e-3:
        return f"{x:.{max(sig - 1, 0)}e}"
    digits = max(sig - 1 - int(math.floor(math.log10(a))), 0)
    return f"{x:.{digits}f}"


def given(v: Any) -> str:
    """A value as the user wrote it (config inputs: no padding to significant digits)."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        return "–"
    return f"{x:g}" if math.isfinite(x) else "–"


def _alt(caption: Parts) -> str:
    """Alt text of a figure: the caption's first clause."""
    return re.split(r"[:.;]\s", _plain(caption), maxsplit=1)[0][:100]


def pct(v: Any, digits: int = 0) -> str:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return "–"
    return "–" if not math.isfinite(x) else f"{100 * x:.{digits}f} %"


_GREEK = {"alpha": "α", "beta": "β", "gamma": "γ", "delta": "δ", "epsilon": "ε", "varepsilon": "ε", "zeta": "ζ",
          "eta": "η", "theta": "θ", "kappa": "κ", "lambda": "λ", "mu": "μ", "nu": "ν", "xi": "ξ", "pi": "π",
          "rho": "ρ", "sigma": "σ", "tau": "τ", "phi": "φ", "varphi": "φ", "chi": "χ", "psi": "ψ", "omega": "ω",
          "Gamma": "Γ", "Delta": "Δ", "Theta": "Θ", "Lambda": "Λ", "Sigma": "Σ", "Phi": "Φ", "Psi": "Ψ",
          "Omega": "Ω"}


def _mathtext_html(s: str) -> str:
    """A small subset of matplotlib mathtext to HTML: greek letters, _x / _{..} and ^x / ^{..}."""
    s = re.sub(r"\\(mathrm|mathit|mathbf|text)\{([^}]*)\}", r"\2", s)
    s = re.sub(r"\\([A-Za-z]+)", lambda m: _GREEK.get(m.group(1), m.group(1)), s)
    out, i = [], 0
    while i < len(s):
        ch = s[i]
        if ch in "_^" and i + 1 < len(s):
            tag = "sub" if ch == "_" else "sup"
            if s[i + 1] == "{":
                j = s.find("}", i + 2)
                j = len(s) if j < 0 else j
                inner, i = s[i + 2 : j], j + 1
            else:
                inner, i = s[i + 1], i + 2
            out.append(f"<{tag}>{html.escape(inner)}</{tag}>")
        else:
            if ch not in "{}":
                out.append(html.escape(ch, quote=False))
            i += 1
    return "".join(out)


def label_inline(label: str, fallback: str) -> Inline:
    """A parameter label (matplotlib text, maybe with $...$ math) as an Inline."""
    lab = label or fallback
    parts = re.split(r"(\$[^$]*\$)", lab)
    h = "".join(_mathtext_html(p[1:-1]) if p.startswith("$") and p.endswith("$") and len(p) > 1
                else html.escape(p, quote=False) for p in parts)
    return Inline(h, h, re.sub(r"<[^>]+>", "", html.unescape(h)))


def unit_text(unit: str) -> str:
    return "–" if unit in ("", "-", "1") else unit
