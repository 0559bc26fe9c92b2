"""A report as a list of blocks, rendered as Markdown (files linked) or as one HTML file
(images and videos inlined as base64, so it opens anywhere alone)."""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field
from pathlib import Path

MIME = {".png": "image/png", ".gif": "image/gif", ".mp4": "video/mp4"}
CSS = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;line-height:1.4}"
       "table{border-collapse:collapse;margin:1em 0;font-size:90%}"
       "td,th{border:1px solid #bbb;padding:3px 7px;text-align:left}th{background:#eee}"
       "img,video{max-width:100%}figure{display:inline-block;margin:0.5em}"
       "pre{background:#f5f5f5;padding:0.7em;overflow:auto;font-size:80%}")


@dataclass
class Doc:
    out: Path
    """The run folder: files are named relative to it."""
    blocks: list[tuple] = field(default_factory=list)

    def heading(self, text: str, level: int = 2) -> None:
        self.blocks.append(("h", level, text))

    def text(self, text: str) -> None:
        self.blocks.append(("p", text))

    def code(self, text: str) -> None:
        self.blocks.append(("pre", text))

    def table(self, header: list[str], rows: list[list[str]]) -> None:
        self.blocks.append(("table", header, rows))

    def media(self, path: str | None, caption: str) -> None:
        """An image or video by its path relative to the run folder (skipped when absent).

        Raises:
            ValueError: ``path`` is absolute or leads out of the run folder (symlinks
                followed): a run folder someone hands over could otherwise put any local file
                into a report that is then published.
        """
        if path and self._inside(path).is_file():
            self.blocks.append(("media", path, caption))

    def _inside(self, path: str) -> Path:
        file = self.out / path
        if Path(path).is_absolute() or not file.resolve().is_relative_to(self.out.resolve()):
            raise ValueError(f"report media {path!r} is not inside the run folder {self.out}; "
                             f"refusing to embed it")
        return file

    def markdown(self) -> str:
        lines: list[str] = []
        for block in self.blocks:
            kind = block[0]
            if kind == "h":
                lines += ["#" * block[1] + " " + block[2], ""]
            elif kind == "p":
                lines += [block[1], ""]
            elif kind == "pre":
                lines += ["```", block[1], "```", ""]
            elif kind == "table":
                lines += ["| " + " | ".join(block[1]) + " |",
                          "|" + "---|" * len(block[1])]
                lines += ["| " + " | ".join(row) + " |" for row in block[2]] + [""]
            else:
                _, path, caption = block
                if path.endswith(".mp4"):
                    lines += [f"[{caption}]({path})", ""]
                else:
                    lines += [f"![{caption}]({path})", ""]
        return "\n".join(lines)

    def html(self, title: str) -> str:
        parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>"
                 f"{html.escape(title)}</title><style>{CSS}</style></head><body>"]
        for block in self.blocks:
            kind = block[0]
            if kind == "h":
                parts.append(f"<h{block[1]}>{html.escape(block[2])}</h{block[1]}>")
            elif kind == "p":
                parts.append(f"<p>{_inline(block[1])}</p>")
            elif kind == "pre":
                parts.append(f"<pre>{html.escape(block[1])}</pre>")
            elif kind == "table":
                head = "".join(f"<th>{_inline(h)}</th>" for h in block[1])
                body = "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in row)
                               + "</tr>" for row in block[2])
                parts.append(f"<table><tr>{head}</tr>{body}</table>")
            else:
                parts.append(self._media_html(block[1], block[2]))
        return "".join(parts) + "</body></html>\n"

    def _media_html(self, path: str, caption: str) -> str:
        file = self.out / path
        data = base64.b64encode(file.read_bytes()).decode()
        src = f"data:{MIME.get(file.suffix, 'application/octet-stream')};base64,{data}"
        tag = (f"<video controls loop muted src='{src}'></video>" if file.suffix == ".mp4"
               else f"<img src='{src}' alt='{html.escape(caption)}'>")
        return f"<figure>{tag}<figcaption>{html.escape(caption)}</figcaption></figure>"


def _inline(text: str) -> str:
    """Markdown's **bold** and *italic* as HTML, the rest escaped."""
    import re

    out = html.escape(text)
    out = re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", out)
    return re.sub(r"\*(.+?)\*", r"<i>\1</i>", out)
