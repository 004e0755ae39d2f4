"""The fast mask-PNG decoder gives libpng's answer on every PNG, and refuses what libpng refuses."""

from __future__ import annotations

import io
import struct
import zlib

import cv2
import numpy as np
import pytest
from PIL import Image

from supnerf_bench.curation import mask_png
from supnerf_bench.curation.mask_png import PngError, decode_mask_png


def libpng(data: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE) > 127


def blobs(h: int, w: int, seed: int) -> np.ndarray:
    """``[h, w]`` uint8 0/255: a few filled ellipses, as an instance mask."""
    rng = np.random.default_rng(seed)
    m = np.zeros((h, w), np.uint8)
    for _ in range(3):
        centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        axes = (int(rng.integers(1, w // 2 + 2)), int(rng.integers(1, h // 2 + 2)))
        cv2.ellipse(m, centre, axes, float(rng.uniform(0, 180)), 0, 360, 255, -1)
    return m


def opencv_png(image: np.ndarray, **params: int) -> bytes:
    flags = []
    for k, v in params.items():
        flags += [getattr(cv2, k), v]
    ok, buf = cv2.imencode(".png", image, flags)
    assert ok
    return buf.tobytes()


def pil_png(image: np.ndarray, mode: str = "L", **kw: object) -> bytes:
    out = io.BytesIO()
    Image.fromarray(image).convert(mode).save(out, format="PNG", **kw)
    return out.getvalue()


def filters_of(data: bytes) -> set[int]:
    w, h = struct.unpack_from(">II", data, 16)
    pos, idat = 8, b""
    while pos < len(data):
        (n,) = struct.unpack_from(">I", data, pos)
        if data[pos + 4 : pos + 8] == b"IDAT":
            idat += data[pos + 8 : pos + 8 + n]
        pos += 12 + n
    rows = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(h, w + 1)
    return set(rows[:, 0].tolist())


def test_opencvs_masks_take_the_fast_path_and_equal_libpng():
    for seed in range(20):
        h, w = [(450, 800), (1, 1), (3, 257), (900, 1600), (37, 5)][seed % 5]
        data = opencv_png(blobs(h, w, seed))
        assert filters_of(data) <= {0, 1}
        fast = mask_png._decode_gray8_sub(data)
        assert fast is not None, (h, w)
        assert fast.shape == (h, w) and fast.dtype == bool
        assert np.array_equal(fast, libpng(data))


def test_grey_levels_either_side_of_127_and_sums_that_wrap():
    # Sub's running sum wraps modulo 256 many times along a row of mixed values
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, size=(64, 300), dtype=np.uint8)
    image[:, :10] = np.array([0, 127, 128, 255, 126, 129, 1, 254, 127, 128], np.uint8)
    data = opencv_png(image)
    assert filters_of(data) <= {0, 1}
    assert np.array_equal(decode_mask_png(data), image > 127)
    assert np.array_equal(decode_mask_png(data), libpng(data))


@pytest.mark.parametrize(
    "encode",
    [
        lambda m: pil_png(m),  # PIL's adaptive filters: Up, Average, Paeth rows
        lambda m: pil_png(m, optimize=True),
        lambda m: pil_png(m, mode="1"),  # 1-bit
        lambda m: pil_png(m, mode="P"),  # palette
        lambda m: pil_png(m, mode="RGB"),
        lambda m: pil_png(m, mode="LA"),
        lambda m: pil_png(m, mode="I;16"),
        lambda m: opencv_png(np.dstack([m, m // 2, m])),  # BGR, weighted to grey by OpenCV
        lambda m: opencv_png(m, IMWRITE_PNG_COMPRESSION=0),
        lambda m: opencv_png(m, IMWRITE_PNG_COMPRESSION=9, IMWRITE_PNG_STRATEGY=cv2.IMWRITE_PNG_STRATEGY_FILTERED),
        lambda m: opencv_png(m, IMWRITE_PNG_BILEVEL=1),
    ],
)
def test_every_other_png_decodes_as_libpng_decodes_it(encode):
    m = blobs(45, 80, seed=3)
    data = encode(m)
    assert np.array_equal(decode_mask_png(data), libpng(data))


def test_adam7_interlaced_pngs_go_to_libpng():
    m = blobs(40, 60, seed=4)
    out = io.BytesIO()
    Image.fromarray(m).save(out, format="PNG")
    data = bytearray(out.getvalue())
    data[28] = 1  # IHDR's interlace byte (PIL writes no interlaced PNG), its CRC made right again
    data[29:33] = struct.pack(">I", zlib.crc32(bytes(data[12:29])))
    assert mask_png._decode_gray8_sub(bytes(data)) is None


def _corrupt_idat_crc(data: bytes) -> bytes:
    pos = 8
    while pos < len(data):
        (n,) = struct.unpack_from(">I", data, pos)
        if data[pos + 4 : pos + 8] == b"IDAT":
            b = bytearray(data)
            b[pos + 8 + n] ^= 0xFF
            return bytes(b)
        pos += 12 + n
    raise AssertionError("no IDAT")


@pytest.mark.parametrize(
    "break_it",
    [
        lambda d: d[: len(d) // 2],  # cut
        lambda d: d[:8],
        lambda d: b"not a png at all",
        lambda d: b"",
        _corrupt_idat_crc,
    ],
)
def test_broken_files_are_refused_or_decoded_exactly_as_libpng_does(break_it):
    data = break_it(opencv_png(blobs(45, 80, seed=5)))
    ours = None
    try:
        ours = decode_mask_png(data)
    except PngError:
        pass
    theirs = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE) if data else None
    if theirs is None:
        assert ours is None
    else:
        assert ours is not None and np.array_equal(ours, theirs > 127)


def test_the_standard_librarys_zlib_gives_the_same_masks(monkeypatch):
    data = opencv_png(blobs(450, 800, seed=6))
    fast = decode_mask_png(data)
    monkeypatch.setattr(mask_png, "_inflate", zlib)
    assert np.array_equal(decode_mask_png(data), fast)
