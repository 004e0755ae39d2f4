"""The documentation stays current: every command's options on its page, every relative link alive."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from supnerf_bench.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
# The reference page of each command (the README's command table links the same pages).
PAGES = {
    "synth": "synthetic-world.md",
    "masks": "masks.md",
    "train-masks": "masks.md",
    "curate": "curation.md",
    "inspect": "curation.md",
    "train": "models-and-training.md",
    "run": "runner-and-metrics.md",
    "report": "report.md",
    "export": "auto-labels.md",
    "evaluate-detections": "auto-labels.md",
}


def _commands() -> dict[str, argparse.ArgumentParser]:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _long_options(parser: argparse.ArgumentParser) -> set[str]:
    found: set[str] = set()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                found |= _long_options(child)
        else:
            found.update(o for o in action.option_strings if o.startswith("--") and o != "--help")
    return found


def test_every_command_has_a_reference_page():
    assert set(_commands()) == set(PAGES)
    readme = (ROOT / "README.md").read_text()
    for page in set(PAGES.values()):
        assert (ROOT / "docs" / page).is_file()
        assert f"(docs/{page}" in readme, f"README's command table does not link docs/{page}"


@pytest.mark.parametrize("command", sorted(PAGES))
def test_every_option_is_documented_on_its_commands_page(command):
    text = (ROOT / "docs" / PAGES[command]).read_text()
    code_spans = re.findall(r"`[^`]*`", text)
    missing = sorted(
        o
        for o in _long_options(_commands()[command])
        if not any(re.search(re.escape(o) + r"(?![\w-])", span) for span in code_spans)
    )
    assert not missing, f"docs/{PAGES[command]} does not name {missing} of `supbench {command}`"


def _slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


@pytest.mark.parametrize("page", ["README.md", *sorted(f"docs/{p.name}" for p in (ROOT / "docs").glob("*.md"))])
def test_relative_links_reach_a_file_and_an_anchor(page):
    path = ROOT / page
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    broken = []
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+://", target) or target.startswith("mailto:"):
            continue
        file_part, _, anchor = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        if not dest.exists():
            broken.append(target)
        elif anchor and dest.suffix == ".md":
            headings = re.findall(r"^#+ (.+)$", re.sub(r"```.*?```", "", dest.read_text(), flags=re.S), flags=re.M)
            if anchor not in {_slug(h) for h in headings}:
                broken.append(target)
    assert not broken, f"{page}: broken links {broken}"
