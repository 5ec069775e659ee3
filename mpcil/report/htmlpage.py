"""Self-contained HTML pages for MLflow's artifact view: tables and short Markdown reports.

MLflow's UI shows a run's ``.html`` artifact whole, in an iframe, where a ``.md`` artifact is
shown as plain text cut at the pane's width. The pages here carry their own style (no scripts,
no external files) and are small enough for the artifact view. :func:`markdown` converts the
subset of Markdown that mpcil's reports use (headings, paragraphs, pipe tables, bullet lists,
inline code, bold); it is not a general Markdown renderer.
"""

from __future__ import annotations

import html
import re
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["Cell", "STYLE", "page", "table", "markdown"]

STYLE = """
body { font-family: -apple-system, "Segoe UI", Roboto, Helvetica, Arial, sans-serif;
       font-size: 12px; color: #11171c; margin: 8px; }
h1 { font-size: 18px; margin: 4px 0 8px; }
h2 { font-size: 16px; margin: 16px 0 6px; }
h3 { font-size: 14px; margin: 14px 0 4px; }
p, li { max-width: 110ch; line-height: 1.4; }
table { border-collapse: collapse; margin: 6px 0 10px; }
caption { caption-side: top; text-align: left; padding: 0 0 6px; color: #445461; }
th, td { border: 1px solid #d1d9e1; padding: 2px 5px; white-space: nowrap; }
th { background: #f2f5f7; font-weight: 600; text-align: center; }
td { text-align: right; font-variant-numeric: tabular-nums; }
td.text { text-align: left; }
th.paper, td.paper { background: #f7f4ec; color: #5f5134; }
tbody tr:nth-child(even) td:not(.paper) { background: #fafbfc; }
code { font-family: ui-monospace, SFMono-Regular, Menlo, monospace; font-size: 11px;
       background: #f2f5f7; padding: 0 3px; border-radius: 3px; }
.note { color: #445461; max-width: 110ch; }
"""
"""The pages' stylesheet (inlined)."""


@dataclass(frozen=True)
class Cell:
    """A table cell: its text (escaped when written) and how it spans and looks.

    Attributes:
        text: the cell's text.
        colspan: columns it spans.
        rowspan: rows it spans.
        css: class names (``text`` left-aligns, ``paper`` marks the paper's values).
        title: a tooltip.
    """

    text: str
    colspan: int = 1
    rowspan: int = 1
    css: str = ""
    title: str = ""

    def render(self, tag: str) -> str:
        """The cell as ``<th>`` or ``<td>``.

        Args:
            tag: ``th`` or ``td``.

        Returns:
            The HTML element.
        """
        attrs = ""
        if self.colspan > 1:
            attrs += f' colspan="{self.colspan}"'
        if self.rowspan > 1:
            attrs += f' rowspan="{self.rowspan}"'
        if self.css:
            attrs += f' class="{html.escape(self.css)}"'
        if self.title:
            attrs += f' title="{html.escape(self.title)}"'
        return f"<{tag}{attrs}>{html.escape(self.text)}</{tag}>"


def _cell(value: Cell | str) -> Cell:
    return value if isinstance(value, Cell) else Cell(str(value))


def table(
    head: Sequence[Sequence[Cell | str]],
    rows: Sequence[Sequence[Cell | str]],
    caption: str = "",
) -> str:
    """An HTML table.

    Args:
        head: header rows (cells may span rows and columns).
        rows: body rows.
        caption: a caption above the table.

    Returns:
        The ``<table>`` element.
    """
    out = ["<table>"]
    if caption:
        out.append(f"<caption>{html.escape(caption)}</caption>")
    out.append("<thead>")
    out += ["<tr>" + "".join(_cell(c).render("th") for c in r) + "</tr>" for r in head]
    out.append("</thead>")
    out.append("<tbody>")
    out += ["<tr>" + "".join(_cell(c).render("td") for c in r) + "</tr>" for r in rows]
    out.append("</tbody>")
    out.append("</table>")
    return "\n".join(out)


def page(title: str, body: str) -> str:
    """A complete HTML document with the inlined stylesheet.

    Args:
        title: the document's title.
        body: the HTML of its body.

    Returns:
        The document.
    """
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{html.escape(title)}</title>\n<style>{STYLE}</style>\n</head>\n"
        f"<body>\n{body}\n</body>\n</html>\n"
    )


_INLINE = (
    (re.compile(r"`([^`]+)`"), r"<code>\1</code>"),
    (re.compile(r"\*\*([^*]+)\*\*"), r"<b>\1</b>"),
)


def _inline(text: str) -> str:
    out = html.escape(text, quote=False)
    for pattern, repl in _INLINE:
        out = pattern.sub(repl, out)
    return out


def _row_cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split(" | ")]


def markdown(text: str) -> str:
    """The HTML of a Markdown text in the subset mpcil's reports use.

    Headings (``#`` to ``###``), paragraphs, pipe tables (a header row, a ``|---|`` line, body
    rows), ``- `` bullet lists, ``inline code`` and ``**bold**``. Everything else is text.

    Args:
        text: the Markdown.

    Returns:
        The HTML fragment.
    """
    out: list[str] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i].rstrip()
        if not line.strip():
            i += 1
            continue
        heading = re.match(r"^(#{1,3}) (.*)$", line)
        if heading:
            level = len(heading.group(1))
            out.append(f"<h{level}>{_inline(heading.group(2))}</h{level}>")
            i += 1
            continue
        if line.lstrip().startswith("|"):
            block = []
            while i < len(lines) and lines[i].lstrip().startswith("|"):
                block.append(lines[i])
                i += 1
            body = [r for r in block[1:] if not re.fullmatch(r"\s*\|?(\s*:?-+:?\s*\|)+\s*", r)]
            out.append("<table>\n<thead>")
            out.append("<tr>" + "".join(f"<th>{_inline(c)}</th>" for c in _row_cells(block[0])))
            out.append("</tr>\n</thead>\n<tbody>")
            for r in body:
                cells = "".join(f'<td class="text">{_inline(c)}</td>' for c in _row_cells(r))
                out.append(f"<tr>{cells}</tr>")
            out.append("</tbody>\n</table>")
            continue
        if line.startswith("- "):
            out.append("<ul>")
            while i < len(lines) and lines[i].startswith("- "):
                out.append(f"<li>{_inline(lines[i][2:])}</li>")
                i += 1
            out.append("</ul>")
            continue
        para = []
        while i < len(lines) and lines[i].strip() and not re.match(r"^(#{1,3} |\||- )", lines[i]):
            para.append(lines[i].strip())
            i += 1
        out.append(f"<p>{_inline(' '.join(para))}</p>")
    return "\n".join(out)
