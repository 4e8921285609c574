"""A document as a list of blocks, written as Markdown and as self-contained HTML.

Blocks: ``("h2", text)``, ``("p", text)``, ``("table", head, rows)`` (rows of text, as
the builders of :mod:`exo.report.summaries` return them), ``("list", items)`` (lines of text,
shown verbatim: commands stay copyable), ``("img", file name, alt text)`` for a PNG in
the document's folder (``("img", file name, alt text, cursor)``: with a time cursor over
it, ``cursor = (group, data-axes JSON)``, which the players of that group move, see
:mod:`exo.report.animation`) and ``("html", markup, markdown)``: ready HTML for the page (a
self-contained player; no external address) and its Markdown stand-in.
"""

from __future__ import annotations

import base64
import html
from pathlib import Path


def _data_uri(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode()


def render(blocks: list[tuple], title: str, folder: Path) -> tuple[str, str]:
    """Markdown (figures as files beside it) and a self-contained HTML page (figures
    embedded), so report.html can be mailed or attached on its own."""
    md, ht = [f"# {title}", ""], [f"<html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
                                  "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}"
                                  "td,th{border:1px solid #ccc;padding:4px 8px}"
                                  "table{border-collapse:collapse}"
                                  "</style></head><body>", f"<h1>{html.escape(title)}</h1>"]
    for kind, *rest in blocks:
        if kind == "h2":
            md += [f"## {rest[0]}", ""]
            ht.append(f"<h2>{html.escape(rest[0])}</h2>")
        elif kind == "p":
            md += [rest[0], ""]
            ht.append(f"<p>{html.escape(rest[0])}</p>")
        elif kind == "table":
            head, rows = rest
            md.append("| " + " | ".join(head) + " |")
            md.append("|" + "---|" * len(head))
            md += ["| " + " | ".join(r) + " |" for r in rows]
            md.append("")
            ht.append("<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr>")
            ht += ["<tr>" + "".join(f"<td>{html.escape(x)}</td>" for x in r) + "</tr>" for r in rows]
            ht.append("</table>")
        elif kind == "list":
            md += [f"- `{x}`" if x.count("`") == 0 else f"- {x}" for x in rest[0]] + [""]
            ht.append("<ul>" + "".join(f"<li><code>{html.escape(x)}</code></li>"
                                       for x in rest[0]) + "</ul>")
        elif kind == "img":
            md += [f"![{rest[1]}]({rest[0]})", ""]
            img = (f"<img src='{_data_uri(folder / rest[0])}' alt='{html.escape(rest[1])}' "
                   "style='max-width:100%;display:block'>")
            if len(rest) > 2 and rest[2] is not None:  # a time cursor drawn over the figure
                group, axes = rest[2]
                img = (f"<div style='position:relative;display:inline-block;max-width:100%'>{img}"
                       f"<canvas class='exo-cursor' data-group='{html.escape(group, quote=True)}' "
                       f"data-axes='{html.escape(axes, quote=True)}' style='position:absolute;"
                       "left:0;top:0;width:100%;height:100%;pointer-events:none'></canvas></div>")
            ht.append(f"<p>{img}</p>")
        elif kind == "html":
            md += [rest[1], ""]
            ht.append(rest[0])
    ht.append("</body></html>")
    return "\n".join(md), "\n".join(ht)
