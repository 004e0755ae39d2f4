"""Headless Chromium checks of a written HTML page: every image decodes, and the screenshot is a page
with colour in it (the figures), not a blank one. Skips where Chromium is not installed."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest


def chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return shutil.which(name)
    return None


def check_page_in_chromium(page: Path, shot: Path, window: str = "1200,2400", min_colour: float = 0.002) -> None:
    """``page``: a static HTML file (relative image links, no script); ``shot``: where its screenshot goes;
    ``min_colour``: the least share of the screenshot's pixels in colour (renders, plot lines)."""
    browser = chromium()
    if browser is None:
        pytest.skip("chromium not installed: apt-get install chromium to run this test")
    html_text = page.read_text()
    srcs = re.findall(r"""<img src=["']([^"']+)["']""", html_text)
    assert srcs and all(not s.startswith(("/", "http")) for s in srcs) and "<script" not in html_text
    # A copy beside the page (same relative links) reports how many images decoded into its title.
    probe = page.with_name(f".probe-{page.name}")
    probe.write_text(
        html_text.replace(
            "</body>",
            "<script>window.onload=()=>{const i=[...document.images];document.title="
            "'loaded '+i.filter(x=>x.complete&&x.naturalWidth>0).length+' of '+i.length;}</script></body>",
        )
    )
    flags = [
        browser,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--allow-file-access-from-files",
        "--virtual-time-budget=10000",
        "--hide-scrollbars",
    ]
    try:
        dom = subprocess.run(flags + ["--dump-dom", probe.as_uri()], capture_output=True, text=True, timeout=120)
        subprocess.run(
            flags + [f"--screenshot={shot}", f"--window-size={window}", page.as_uri()],
            capture_output=True,
            timeout=120,
        )
    finally:
        probe.unlink()
    assert f"<title>loaded {len(srcs)} of {len(srcs)}</title>" in dom.stdout, dom.stdout[:300] + dom.stderr[-500:]
    import cv2

    img = cv2.imread(str(shot))
    assert img is not None and img.shape[0] > 100
    assert img.std() > 10  # not a blank page
    # Some of the page is neither white nor grey text: the figures' colours are there.
    colourful = (img.max(axis=2).astype(int) - img.min(axis=2).astype(int)) > 60
    assert colourful.mean() > min_colour, colourful.mean()
