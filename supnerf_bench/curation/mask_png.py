"""Instance-mask PNGs (the authors' ``pred_instance`` layout) decoded to ``mask > 127``, fast.

A curation decodes every instance PNG of every image it keeps a view of: 784 of them, 1.6-2.1 ms
each with ``cv2.imread`` (40 % of ``supbench curate`` on the mini world's val split, 2-core AMD EPYC).
Most of that is zlib's inflate (about 1.1 ms) and libpng's unfiltering, a byte at a time. The masks
are 8-bit grayscale, non-interlaced, every row filtered with ``None`` or ``Sub`` (what OpenCV writes),
so the decoding here is:

- the chunks walked and their CRCs checked (a corrupt file is refused, as libpng refuses it);
- the IDAT stream inflated with zlib-ng where installed (0.25 ms; the standard library's zlib
  otherwise);
- ``Sub`` undone for every row at once: a row's values are its running sum modulo 256, NumPy's
  ``cumsum`` in uint8, written into the output's own bytes and thresholded there (0.25 ms a mask,
  against libpng's 1.7 ms).

Every other PNG (other filters, bit depths, colour types, interlaced) and every file this walk does
not understand goes to ``cv2.imdecode``, so the result is always libpng's: ``tests/test_mask_png.py``
compares the two on masks written by OpenCV and by PIL, and on broken files.
"""

from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np

try:  # zlib-ng inflates the same streams 3-4x faster; the standard library's zlib is the fallback
    from zlib_ng import zlib_ng as _inflate
except ImportError:  # pragma: no cover (setup.cfg installs it)
    _inflate = zlib

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_FILTER_NONE, _FILTER_SUB = 0, 1


class PngError(ValueError):
    """A PNG that cannot be decoded (cut, corrupt CRC, bad stream)."""


def decode_mask_png(data: bytes) -> np.ndarray:
    """``[H, W]`` bool: pixel value > 127 of a PNG's grayscale image (libpng's decoding, any PNG).

    Raises :class:`PngError` for a file that libpng would not decode either.
    """
    fast = _decode_gray8_sub(data)
    if fast is not None:
        return fast
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_GRAYSCALE) if data else None
    if image is None:
        raise PngError("not a decodable PNG")
    return image > 127


def _decode_gray8_sub(data: bytes) -> np.ndarray | None:
    """The fast path: None where the PNG is not 8-bit grayscale with None/Sub rows, or the walk fails
    in a way libpng should judge (it then decides: an error, or an image)."""
    if not data.startswith(_SIGNATURE):
        return None
    pos, n = len(_SIGNATURE), len(data)
    header = None
    idat: list[bytes] = []
    while True:
        if pos + 12 > n:
            return None  # cut before IEND: libpng's call
        (length,) = struct.unpack_from(">I", data, pos)
        kind = data[pos + 4 : pos + 8]
        end = pos + 8 + length
        if end + 4 > n:
            return None
        body = data[pos + 8 : end]
        (crc,) = struct.unpack_from(">I", data, end)
        if zlib.crc32(body, zlib.crc32(kind)) != crc:
            return None
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body) if length == 13 else None
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
        elif kind == b"PLTE":
            return None
        pos = end + 4
    if header is None or not idat:
        return None
    width, height, depth, colour, compression, filtering, interlace = header
    if (depth, colour, compression, filtering, interlace) != (8, 0, 0, 0, 0) or width == 0 or height == 0:
        return None
    try:
        raw = _inflate.decompress(b"".join(idat))
    except zlib.error:
        return None
    if len(raw) != height * (width + 1):
        return None
    rows = np.frombuffer(raw, dtype=np.uint8).reshape(height, width + 1)
    filters = rows[:, 0]
    sub = filters == _FILTER_SUB
    if not np.all(sub | (filters == _FILTER_NONE)):
        return None  # Up, Average, Paeth: the row above matters
    body = rows[:, 1:]
    # Unfiltered in place in the output's own bytes, then thresholded in place: no temporary of the
    # image's size (fresh arrays of a few hundred KB cost more in page faults than the arithmetic).
    out = np.empty((height, width), dtype=bool)
    values = out.view(np.uint8)
    if sub.all():
        np.cumsum(body, axis=1, dtype=np.uint8, out=values)  # Sub: the row's running sum modulo 256
    else:
        values[...] = body  # None: the bytes are the values
        values[sub] = np.cumsum(body[sub], axis=1, dtype=np.uint8)
    np.greater(values, 127, out=out)
    return out
