"""Small file helpers shared by every stage: checksums and all-or-nothing writes."""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_json(path: str | Path, error: Callable[[str], Exception], label: str = "") -> object:
    """The parsed contents of the JSON file ``path``.

    Text that is not JSON (or not UTF-8) raises ``error`` with one line naming the file, after
    ``label`` (e.g. the option that gave it); a missing file is the caller's to report first.
    """
    try:
        return json.loads(Path(path).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise error(f"{label}{path}: not valid JSON ({exc})") from None


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to a hidden temporary file beside ``path`` and rename it into place."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path


def atomic_torch_save(obj: object, path: str | Path) -> Path:
    """``torch.save`` into a temporary file beside ``path``, then rename: a killed run never leaves half a file."""
    import torch

    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)
    return path


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used: the message names the file and what is wrong."""


TRUST_HINT = (
    "if you trust this file and its source, pass --trust-checkpoint (trust=True in Python; dangerous: a pickle "
    "can run arbitrary code)"
)


def safe_torch_load(path: str | Path, *, trust: bool = False, map_location: str = "cpu") -> object:
    """The object saved in ``path`` by ``torch.save``, read without running code from the file.

    ``weights_only=True`` admits tensors, containers and plain Python values, which is all
    that the toolkit's checkpoints and the authors' released ones hold. A file that needs any
    other global is refused (``trust=True`` loads it anyway, as a full pickle). Every failure
    raises :class:`CheckpointError` naming the file.
    """
    import pickle

    import torch

    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} not found")
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} is not a file")
    if path.stat().st_size == 0:
        raise CheckpointError(f"checkpoint {path} is empty (0 bytes)")
    try:
        return torch.load(path, map_location=map_location, weights_only=not trust)
    except pickle.UnpicklingError as exc:
        text = str(exc)
        if "Unsupported global:" in text:
            name = text.split("Unsupported global:")[1].split()[1:2]
            what = f" ({name[0]})" if name else ""
            raise CheckpointError(
                f"checkpoint {path} holds Python objects other than tensors and plain values{what}: refused, "
                f"since loading it would run code from the file; {TRUST_HINT}"
            ) from None
        detail = text.split("WeightsUnpickler error:")[-1].strip().splitlines()[0] if text else "unreadable"
        raise CheckpointError(
            f"checkpoint {path} could not be read: truncated, corrupt or not a PyTorch checkpoint ({detail})"
        ) from None
    except (RuntimeError, EOFError, OSError, ValueError, KeyError, AttributeError, IndexError) as exc:
        # torch's messages run to several sentences of advice: the first says what failed.
        first = (str(exc).splitlines() or [type(exc).__name__])[0].split(". ")[0][:160]
        raise CheckpointError(
            f"checkpoint {path} could not be read: truncated, corrupt or not a PyTorch checkpoint ({first})"
        ) from None


class OutsideDatarootError(ValueError):
    """A path read from a dataset table that points outside the dataroot."""


def path_inside(root: str | Path, relative: str) -> Path:
    """``root / relative``, for a path named by a dataset table (a filename, an image key).

    The check is lexical: an absolute path, or one whose ``..`` parts climb above ``root``, raises
    :class:`OutsideDatarootError`. Symbolic links the user placed inside the dataroot (a
    ``samples/`` folder on another disk, as many nuScenes installs have) are still followed:
    the table cannot name a file outside, the user can.
    """
    rel = str(relative).replace("\\", "/")
    norm = os.path.normpath(rel)
    if os.path.isabs(rel) or norm == ".." or norm.startswith("../") or "\0" in rel:
        raise OutsideDatarootError(f"path {relative!r} points outside the dataroot {root}")
    return Path(root) / norm
