"""The renders a run kept (``renders/<object>_it<k>.png``), read for the per-object pages and the grids.

Each render is read under the toolkit's rule for user-supplied folders
(:func:`supnerf_bench.fileio.read_bytes_inside`: a regular file inside the result folder, reached by
no symbolic link out of it, at most :data:`RENDER_MAX_BYTES`) and must be a whole PNG that decodes.
A render that fails either is not shown: the per-object page and the qualitative grid show a
placeholder in its place, and the report prints one warning per result folder that names each such
file and why (:func:`render_warning`). A damaged render costs only its picture, never the report:
no number of the report comes from a render.
"""

from __future__ import annotations

import io
import os

from supnerf_bench.fileio import InputFileError, image_truncation, read_bytes_inside
from supnerf_bench.report.collect import ResultFolder

# A render is a small PNG (RGB | depth of one object, 16 to a few hundred pixels high).
RENDER_MAX_BYTES = 32 << 20
RENDER_MAX_PIXELS = 4096 * 4096
PLACEHOLDER = "render not shown"
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_LISTED = 5  # files named in one warning line; the rest are counted


def render_name(object_id: str, iteration: int) -> str:
    """The render of ``object_id`` at ``iteration`` in its result folder (the runner's ``save_render`` names)."""
    return f"renders/{object_id.replace('/', '_')}_it{iteration:03d}.png"


def render_present(folder: ResultFolder, object_id: str, iteration: int) -> bool:
    """Whether the run left a file (or a link, FIFO, ...) under that render's name."""
    return os.path.lexists(folder.path / render_name(object_id, iteration))


def png_problem(data: bytes) -> str | None:
    """Why ``data`` is not a whole, decodable PNG of a render's size, or None when it is."""
    if not data:
        return "empty file (0 bytes)"
    if not data.startswith(_PNG_SIGNATURE):
        return f"not a PNG file ({len(data)} bytes)"
    cut = image_truncation(data)
    if cut:
        return f"{cut}: the file is cut short"
    from PIL import Image

    try:
        with Image.open(io.BytesIO(data)) as image:
            if image.width * image.height > RENDER_MAX_PIXELS:
                return f"{image.width}x{image.height} pixels, more than a render has"
            image.load()
    except (OSError, SyntaxError, ValueError, Image.DecompressionBombError) as exc:
        return f"not a readable PNG ({exc})"
    return None


def read_render(folder: ResultFolder, object_id: str, iteration: int) -> tuple[bytes | None, str | None]:
    """``(png bytes, None)`` for a usable render; ``(None, None)`` where the run kept none; ``(None, why)``
    for one that is damaged or refused, recorded in ``folder.render_problems`` for :func:`render_warning`."""
    rel = render_name(object_id, iteration)
    named = folder.path / rel
    if not os.path.lexists(named):
        return None, None
    try:
        data = read_bytes_inside(folder.path, rel, max_bytes=RENDER_MAX_BYTES)
    except InputFileError as exc:
        folder.render_problems[str(named)] = str(exc)
        return None, exc.reason
    except FileNotFoundError:  # a link to nothing
        why = "a symbolic link to nothing"
        folder.render_problems[str(named)] = f"{named}: {why}"
        return None, why
    why = png_problem(data)
    if why:
        folder.render_problems[str(named)] = f"{named}: {why}"
        return None, why
    return data, None


def render_warning(folder: ResultFolder) -> str | None:
    """One line naming every render of ``folder`` that was not shown and why (None: all were shown)."""
    problems = [folder.render_problems[name] for name in sorted(folder.render_problems)]
    if not problems:
        return None
    listed = "; ".join(problems[:_LISTED])
    more = f"; and {len(problems) - _LISTED} more" if len(problems) > _LISTED else ""
    return (
        f"warning: {folder.path}: {len(problems)} render(s) not shown (a placeholder in their place on the "
        f"per-object page and in the qualitative grid): {listed}{more}"
    )
