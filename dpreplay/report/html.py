"""Self-contained HTML: figures embedded as base64 PNG, no network, and every
text from a log or plan escaped (a log cannot inject markup); the same for
Markdown (``md_text``, ``md_code``), whose renderers pass raw HTML through."""

from __future__ import annotations

import base64
import html
import io
import re

import matplotlib.pyplot as plt

CSS = """body{font-family:system-ui,Segoe UI,Helvetica,Arial,sans-serif;margin:2em auto;max-width:1100px;color:#222}
h1{font-size:1.6em}h2{font-size:1.25em;border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;margin:.6em 0}td,th{border:1px solid #ccc;padding:.25em .6em;text-align:left;font-size:.92em}
th{background:#f3f3f3}.pass{background:#d9f2d9}.warn{background:#fff2cc}.fail{background:#f8d0d0}.n\\/a{color:#888}
figure{margin:1em 0}figcaption{font-size:.9em;color:#555}.note{border:1px dashed #999;min-height:4em;padding:.4em}
code{background:#f5f5f5;padding:0 .2em}figure img,figure svg{max-width:100%;height:auto}nav ol{margin:.3em 0}
.conventions{font-size:.9em;color:#444}table.trace{font-size:.85em}table.trace th{font-weight:600;white-space:nowrap}table.trace td{word-break:break-all}
@page{size:A4;margin:14mm}
@media print{body{margin:0;max-width:none}figure,tr{break-inside:avoid}h2{break-after:avoid}nav a{color:#222}figure img{max-height:11.5cm;width:auto}figcaption{break-before:avoid}}"""


def esc(x) -> str:
    return html.escape(str(x), quote=True)


_MD_SPECIAL = str.maketrans({c: "\\" + c for c in "\\`*[]|"})
_MD_TAG = re.compile(r"<(?=[A-Za-z/!?])")
_MD_AMP = re.compile(r"&(?=#?\w+;)")
_MD_BLOCK = re.compile(r"^([#>+=-]|\d+[.)])")


def md_text(x) -> str:
    """Text for Markdown: on one line; an entity for every < that could open an
    HTML tag and every & that could start an entity; the characters of links,
    images, code, emphasis and tables backslash-escaped, and a leading block
    marker (#, >, -, 1.) too: a plan cannot add markup ("<= 0.05" stays as it is)."""
    one = " ".join(str(x).split())
    out = _MD_AMP.sub("&amp;", one)
    out = _MD_TAG.sub("&lt;", out).translate(_MD_SPECIAL)
    return _MD_BLOCK.sub(r"\\\1", out)


def md_code(x) -> str:
    """An inline code span holding ``x`` literally (fenced with more backticks than it holds)."""
    one = " ".join(str(x).split())
    ticks = 1
    while "`" * ticks in one:
        ticks += 1
    fence = "`" * ticks
    pad = " " if one.startswith("`") or one.endswith("`") else ""
    return f"{fence}{pad}{one}{pad}{fence}"


def fig_tag(fig, caption: str = "", alt: str = "") -> str:
    buf = io.BytesIO()  # every figure lays itself out (tight_layout): one draw, not bbox_inches="tight"'s second
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    data = base64.b64encode(buf.getvalue()).decode()
    return _figure(f'<img alt="{esc(alt or caption)}" src="data:image/png;base64,{data}">', caption)


def fig_svg(fig, caption: str = "") -> str:
    """A figure inline as SVG: what its artists link to (``urls``) can be clicked."""
    buf = io.StringIO()
    fig.savefig(buf, format="svg")
    plt.close(fig)
    svg = buf.getvalue()
    return _figure(svg[svg.index("<svg"):], caption)  # the XML prologue and doctype are not HTML


def _figure(inner: str, caption: str) -> str:
    cap = f"<figcaption>{esc(caption)}</figcaption>" if caption else ""
    return f"<figure>{inner}{cap}</figure>"


def table(rows, header=None, level_col: int | None = None, html_col: int | None = None) -> str:
    """An HTML table, every cell escaped but column ``html_col`` (markup the caller built, e.g. a link)."""
    out = ["<table>"]
    if header:
        out.append("<tr>" + "".join(f"<th>{esc(h)}</th>" for h in header) + "</tr>")
    for r in rows:
        cells = []
        for i, c in enumerate(r):
            cls = f' class="{esc(c)}"' if level_col is not None and i == level_col else ""
            cells.append(f"<td{cls}>{c if i == html_col else esc(_fmt(c))}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def trace_table(rows) -> str:
    """The traceability block (``provenance.of_run`` / ``generated`` rows): label, text."""
    return "<table class=\"trace\">" + "".join(f"<tr><th>{esc(k)}</th><td>{esc(v)}</td></tr>" for k, v in rows) + "</table>"


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def page(title: str, body: list[str]) -> str:
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{esc(title)}</title><style>{CSS}</style></head><body>\n<h1>{esc(title)}</h1>\n"
            + "\n".join(body) + "\n</body></html>\n")


def flat(d: dict, prefix: str = "") -> list[tuple[str, object]]:
    """Nested summary -> (dotted key, value) rows (lists of numbers are left out)."""
    rows = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            rows += flat(v, key + ".")
        elif isinstance(v, (list, tuple)) and len(v) > 8:
            continue
        else:
            rows.append((key, v))
    return rows
