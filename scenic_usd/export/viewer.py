"""``scenic-usd view``: one self-contained HTML page that plays a shot in a web browser.

The page inlines everything it needs, so it works offline and from ``file://``: the shot as a
base64 GLB (``scenic_usd.export.gltf``), a vendored, pinned three.js bundle
(``web/vendor/three.bundle.min.js``, built by ``tools/vendor_web.sh``; its licence and versions
beside it) as a classic script, and the viewer (``web/viewer.js``, one readable module) as an
inline module script. The page is written to a temporary sibling and renamed into place, so a
failed run leaves no file.
"""

from __future__ import annotations

import base64
import html
import os
import re
import webbrowser
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from scenic_usd.errors import InputError
from scenic_usd.io.atomic import write_text_atomic

if TYPE_CHECKING:
    from scenic_usd.export.gltf import ExportResult

WEB = Path(__file__).parent / "web"
BUNDLE = WEB / "vendor" / "three.bundle.min.js"
VERSIONS = WEB / "vendor" / "VERSIONS.txt"
_PLACEHOLDER = re.compile(r"\{\{(TITLE|THREE_VERSION|GLB_BASE64|THREE_BUNDLE|VIEWER_JS)\}\}")
_GLB_MAGIC = b"glTF"


def three_version() -> str:
    """The vendored three.js version, from VERSIONS.txt ("three@0.187.0 ...")."""
    m = re.search(r"^three@(\S+)", VERSIONS.read_text(encoding="utf-8"), re.M) if VERSIONS.is_file() else None
    return m.group(1) if m else "unknown"


def _inline_script(source: str) -> str:
    """JavaScript made safe inside <script>...</script>: an HTML parser ends the element at the
    first "</script" and treats "<!--" specially; both are written with an escaped slash or
    bang, which means the same thing inside a JS string, template or regular expression."""
    source = re.sub(r"</(script)", r"<\\/\1", source, flags=re.I)
    return source.replace("<!--", "<\\!--")


def render_viewer(glb: bytes, title: str = "scenic-usd shot", where: str = "glb") -> str:
    """The page's HTML text for the GLB bytes ``glb`` (``where`` names them in an error)."""
    if not glb.startswith(_GLB_MAGIC):
        raise InputError(where, "not a binary glTF (GLB) file")
    if not BUNDLE.is_file():
        raise FileNotFoundError(f"{BUNDLE}: the vendored three.js bundle is missing; run tools/vendor_web.sh")
    values = {
        "TITLE": html.escape(title),
        "THREE_VERSION": html.escape(three_version()),
        "GLB_BASE64": base64.b64encode(glb).decode("ascii"),
        "THREE_BUNDLE": _inline_script(BUNDLE.read_text(encoding="utf-8")),
        "VIEWER_JS": _inline_script((WEB / "viewer.js").read_text(encoding="utf-8")),
    }
    template = (WEB / "viewer.html").read_text(encoding="utf-8")
    # One pass: text inserted for one placeholder is never searched for another.
    return _PLACEHOLDER.sub(lambda m: values[m.group(1)], template)


def write_viewer(glb: bytes | str | os.PathLike, out_html: str | os.PathLike, title: str | None = None) -> Path:
    """Write the self-contained page for ``glb`` (GLB bytes, or the path of a .glb file) to
    ``out_html``, atomically. Returns the output path."""
    if isinstance(glb, (bytes, bytearray, memoryview)):
        data, where = bytes(glb), "glb"
        title = title or Path(out_html).stem
    else:
        path = Path(glb)
        if not path.is_file():
            raise InputError(path, "no such GLB file")
        data, where = path.read_bytes(), str(path)
        title = title or path.stem
    page = render_viewer(data, title=title, where=where)
    out = Path(out_html)
    write_text_atomic(out, page)
    return out


def check_output(out_html: str | os.PathLike) -> Path:
    """``out_html`` if a page can be written there (an InputError otherwise)."""
    out = Path(out_html)
    if out.suffix.lower() not in (".html", ".htm"):
        raise InputError(out, "the page must be written to a .html file")
    if out.is_dir():
        raise InputError(out, "is a folder; give a .html file to write")
    if out.parent.exists() and not out.parent.is_dir():
        raise InputError(out.parent, "is not a folder")
    return out


@dataclass
class ViewResult:
    path: Path
    bytes: int  # of the page
    export: ExportResult  # what the embedded GLB holds

    def summary(self) -> str:
        return f"{self.bytes / 1e6:.1f} MB page; the shot's glTF: {self.export.summary()}"


def view(shot_path: str | os.PathLike, out_html: str | os.PathLike, sample: int | None = None,
         max_triangles: int | None = None, open_browser: bool = False, title: str | None = None) -> ViewResult:
    """Export ``shot_path`` to GLB in memory (``scenic_usd.export.gltf.build_gltf``) and write
    the page that plays it to ``out_html``; ``open_browser`` then opens it in the default
    browser. The shot must have motion (an ``InputError`` otherwise); nothing is written when
    anything fails."""
    from scenic_usd.export.gltf import build_gltf

    shot = Path(shot_path)
    if not shot.is_file():
        raise InputError(shot, "no such file")
    out = check_output(out_html)
    glb, result = build_gltf(shot, ".glb", sample=sample, max_triangles=max_triangles)
    write_viewer(glb, out, title=title or shot.stem)
    if open_browser:
        webbrowser.open(out.resolve().as_uri())
    return ViewResult(out, out.stat().st_size, result)
