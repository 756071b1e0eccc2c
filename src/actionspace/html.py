"""A self-contained HTML copy of a Markdown report: every figure embedded as a data URI."""

from __future__ import annotations

import base64
import html as _html
import re
from pathlib import Path

STYLE = """
body { font-family: system-ui, sans-serif; max-width: 72rem; margin: 2rem auto;
       padding: 0 1rem; line-height: 1.45; color: #222; }
table { border-collapse: collapse; margin: 0.8rem 0; font-size: 0.9rem; }
th, td { border: 1px solid #ccc; padding: 0.25rem 0.5rem; text-align: left;
         vertical-align: top; }
th { background: #f3f3f3; }
img { max-width: 100%; }
.wide { overflow-x: auto; max-width: 100%; }
code { background: #f6f6f6; padding: 0 0.2rem; }
"""


def embed_images(html: str, base: Path) -> tuple[str, list[str]]:
    """Replace ``src="FILE.png"`` (relative to ``base``) by base64 data URIs.

    Returns the new HTML and the files embedded; a missing file is an error (a report
    must not reference a figure it does not have)."""
    used: list[str] = []

    def sub(m: re.Match) -> str:
        src = _html.unescape(m.group(1))
        if src.startswith(("data:", "http://", "https://")):
            return m.group(0)
        path = base / src
        if not path.is_file():
            raise FileNotFoundError(f"the report references {src}, which is not in {base}")
        used.append(src)
        data = base64.b64encode(path.read_bytes()).decode()
        return f'src="data:image/png;base64,{data}"'

    return re.sub(r'src="([^"]+)"', sub, html), used


def to_html(markdown_text: str, base: Path, title: str = "actionspace report") -> str:
    """The page: Markdown's HTML with every figure embedded, styled to fit the window."""
    import markdown

    body = markdown.markdown(markdown_text, extensions=["tables", "fenced_code"])
    body, _ = embed_images(body, base)
    # a table wider than the page scrolls in its own box: the page never scrolls sideways
    body = body.replace("<table>", '<div class="wide"><table>').replace("</table>",
                                                                        "</table></div>")
    return (f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{_html.escape(title)}"
            f"</title><style>{STYLE}</style></head><body>\n{body}\n</body></html>\n")
