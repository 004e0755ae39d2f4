"""Small file helpers shared by every stage: checksums, all-or-nothing writes, output ownership.

The rules every command's outputs follow (docs/bad-input.md):

* a write failure names the file (:func:`write_failure`);
* JSON never holds NaN or infinity (:func:`dumps_json`: they become ``null``);
* one writer per output (:func:`output_lock`): a second one gets a line naming the holder;
* an output never equals or lies inside one of the command's inputs (:func:`refuse_out_in_inputs`);
* a command deletes only files it wrote itself, inside its output, unchanged since
  (:func:`remove_owned_files`);
* every multi-file commit has named commit points (:func:`commit_point`) at which the tests kill
  the process, to show that a rerun resumes exactly.

And one rule for what commands read from a folder the user supplies (a result folder, a dataroot):
nothing read through the folder leaves it, only regular files are read, and every read is bounded
(:func:`open_inside`, :func:`read_bytes_inside`, :func:`iter_files_inside`, :func:`checked_inside`).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import math
import os
import signal
import stat
import time
from collections.abc import Callable, Collection, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO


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


class OutputError(ValueError):
    """An output that cannot be written as asked: busy, inside an input, or not the toolkit's to replace."""


def write_failure(path: str | Path, exc: OSError) -> OSError:
    """``exc`` as an ``OSError`` that names ``path`` (a full disk fails in ``write``, which names no file)."""
    return OSError(exc.errno, exc.strerror or str(exc), str(path))


def replace_file(src: str | Path, dst: str | Path) -> Path:
    """``os.replace(src, dst)``: the switch of a commit; a failure is an ``OSError`` naming ``dst``."""
    try:
        os.replace(src, dst)
    except OSError as exc:
        raise write_failure(dst, exc) from None
    return Path(dst)


def write_temporary(path: str | Path, data: bytes) -> Path:
    """``data`` in the hidden temporary file beside ``path`` (flushed to disk), for a later :func:`replace_file`.

    Returns the temporary's path. A failure removes it and raises an ``OSError`` naming ``path``.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise write_failure(path, exc) from None
    return tmp


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to a hidden temporary file beside ``path`` and rename it into place.

    A failure (a full disk, a read-only folder) removes the temporary file and raises an
    ``OSError`` naming ``path``; ``path`` itself is then unchanged.
    """
    tmp = write_temporary(path, data)
    try:
        return replace_file(tmp, path)
    except OSError:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to a hidden temporary file beside ``path`` and rename it into place."""
    return atomic_write_bytes(path, text.encode())


def finite_json(obj: object) -> object:
    """``obj`` with every NaN or infinite float replaced by ``None`` (strict JSON has neither)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_json(v) for v in obj]
    if hasattr(obj, "item") and hasattr(obj, "dtype"):  # a numpy scalar
        return finite_json(obj.item())
    return obj


def dumps_json(obj: object, **kwargs: object) -> str:
    """``json.dumps`` of :func:`finite_json` of ``obj``: never a bare ``NaN`` or ``Infinity``."""
    return json.dumps(finite_json(obj), allow_nan=False, **kwargs)  # type: ignore[arg-type]


def atomic_write_json(path: str | Path, obj: object, **kwargs: object) -> Path:
    """:func:`atomic_write_text` of :func:`dumps_json`."""
    return atomic_write_text(path, dumps_json(obj, **kwargs))


# --- output ownership -------------------------------------------------------------------------

LOCK_NAME = ".supbench.lock"


def lock_path(out: str | Path) -> Path:
    """The lock file of an output: ``out/.supbench.lock`` for a folder, ``.<name>.lock`` beside a file.

    An output whose name has a suffix (``masks.parquet``, ``metrics.json``) is a file output.
    """
    out = Path(out)
    if out.is_dir() or (not out.exists() and not out.suffix):
        return out / LOCK_NAME
    return out.with_name(f".{out.name}.lock")


@contextlib.contextmanager
def output_lock(out: str | Path, command: str, option: str = "--out") -> Iterator[Path]:
    """Hold the one writer's lock of the output ``out`` for the duration of the block.

    A second writer raises :class:`OutputError` naming the holder (its process id, command and
    start time) instead of racing for the same temporary files. The lock is an ``fcntl`` lock
    on a small file: the kernel releases it when the holder exits, killed or not, so a stale
    lock file never blocks a rerun. Where ``fcntl`` is missing (Windows) there is no lock.
    """
    path = lock_path(out)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fh = open(path, "a+")
    except OSError as exc:
        raise OutputError(f"{out} [{option}]: cannot write there ({exc.strerror or exc})") from None
    try:
        try:
            import fcntl
        except ImportError:  # pragma: no cover - no POSIX locks
            fcntl = None  # type: ignore[assignment]
        if fcntl is not None:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                if exc.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                    raise
                fh.seek(0)
                holder = fh.read().strip() or "another process"
                raise OutputError(
                    f"{out} [{option}]: being written by another supbench process ({holder}): wait "
                    "for it to end, or choose another output"
                ) from None
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()}, supbench {command}, since {time.strftime('%Y-%m-%d %H:%M:%S')}\n")
        fh.flush()
        yield path
    finally:
        fh.close()


def _resolved(path: str | Path) -> Path:
    return Path(os.path.abspath(Path(path).expanduser().resolve()))


def refuse_out_in_inputs(out: str | Path, inputs: dict[str, str | Path | None], option: str = "--out") -> None:
    """Refuse an output that is one of the command's inputs or lies inside one of them.

    ``inputs`` maps each input's option (``--results``, ``--run``) to its path (None: not given).
    Writing there would replace or mix into what the command is reading.
    """
    target = _resolved(out)
    for name, given in inputs.items():
        if given is None:
            continue
        source = _resolved(given)
        if target == source:
            raise OutputError(
                f"{out} [{option}]: is the command's input {name} {given}: writing it would "
                "replace what is being read; choose another output"
            )
        if source.is_dir() and target.is_relative_to(source):
            raise OutputError(
                f"{out} [{option}]: lies inside the command's input {name} {given}: choose an output outside it"
            )


def check_out_folder(out: str | Path, option: str = "--out") -> Path:
    """The folder a command writes into, checked before anything is read or written: a file there is refused
    (:class:`OutputError`, one line and exit code 2). The one such check of every command that writes a
    folder (curate, train-masks, run, export --format mesh, report); what it may then replace inside the
    folder is :func:`owns_file`'s rule (curation and the run folder: :func:`remove_owned_files` over their
    listings, the same rule)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out} [{option}]: is a file, not a folder")
    return out


def owned_file_entry(folder: str | Path, name: str) -> tuple[str, str]:
    """``(name, sha256)`` of a file a command wrote into ``folder``, for its listing of owned files."""
    return name, sha256_file(Path(folder) / name)


def owns_file(
    folder: str | Path, name: str, listing: Mapping[str, str | None], pending: Collection[str] = frozenset()
) -> bool:
    """Whether ``folder/name`` is a file the command that writes ``folder`` wrote, so that it may replace it.

    The one ownership rule of every command that writes a folder (report, mesh export; curation and the
    run folder keep their own listings in the same form): a regular file (no symbolic link), and either
    ``pending`` (a name an interrupted run was about to write) or listed in ``listing`` (``{name: sha256}``,
    the command's index of its files) with its SHA-256 unchanged. A name listed without a checksum (the
    listing of an older version) counts as the command's own.
    """
    path = Path(folder) / name
    if not path.is_file() or path.is_symlink():
        return False
    if name in pending:
        return True
    return name in listing and (listing[name] is None or sha256_file(path) == listing[name])


def remove_owned_files(folder: str | Path, listing: object, keep: frozenset[str] | set[str] = frozenset()) -> list[str]:
    """Delete the files of ``listing`` (``{relative name: sha256}``) that ``folder`` no longer needs.

    A listing is data that anyone may have edited, so a name is removed only when it is a
    relative path that stays inside ``folder`` (symbolic links resolved), names a regular file,
    and that file's SHA-256 is still the recorded one (a file the user changed since is theirs).
    Names in ``keep`` are never removed. Returns the names left in place for these reasons.
    """
    folder = Path(folder)
    root = _resolved(folder)
    entries = listing.items() if isinstance(listing, dict) else ((n, None) for n in (listing or []))
    left: list[str] = []
    for name, digest in entries:
        if not isinstance(name, str) or name in keep:
            continue
        try:
            path = path_inside(folder, name)
        except OutsideDatarootError:
            left.append(name)
            continue
        if not _resolved(path).is_relative_to(root) or not path.is_file() or path.is_symlink():
            left.append(name)
            continue
        if not isinstance(digest, str) or sha256_file(path) != digest:
            left.append(name)
            continue
        path.unlink()
    return left


# --- commit points (fault injection for the kill tests) ---------------------------------------

KILL_ENV = "SUPBENCH_KILL_AT"
_COMMIT_HITS: dict[str, int] = {}


def commit_point(name: str) -> None:
    """A named step of a multi-file commit; the kill tests end the process here.

    ``SUPBENCH_KILL_AT=name`` (or ``name:k``, the k-th time the step is reached) sends this
    process SIGKILL at that step: what a power cut or the OOM killer would do. Unset, this costs
    a dictionary lookup.
    """
    target = os.environ.get(KILL_ENV)
    if not target:
        return
    want, _, count = target.partition(":")
    if want != name:
        return
    _COMMIT_HITS[name] = _COMMIT_HITS.get(name, 0) + 1
    if _COMMIT_HITS[name] >= (int(count) if count else 1):
        os.kill(os.getpid(), signal.SIGKILL)


def atomic_torch_save(obj: object, path: str | Path) -> Path:
    """``torch.save`` into a temporary file beside ``path``, then rename: a killed run never leaves half a file."""
    import torch

    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        torch.save(obj, tmp)
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise write_failure(path, exc) from None
    return path


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used: the message names the file and what is wrong."""


TRUST_HINT = (
    "if you trust this file and its source, pass --trust-checkpoint (trust=True in Python; dangerous: a pickle "
    "can run arbitrary code)"
)


def _check_checkpoint_file(path: Path) -> None:
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} not found")
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} is not a file")
    if path.stat().st_size == 0:
        raise CheckpointError(f"checkpoint {path} is empty (0 bytes)")


def plain_data_globals() -> list:
    """The classes beyond tensors and builtins that a checkpoint may hold and still load without trust:
    ``argparse.Namespace`` (a training script's arguments, which some authors' checkpoints keep) and what
    NumPy arrays and dtypes are rebuilt from (a saved random state). Each is rebuilt from its data:
    a namespace's attributes, an array's bytes."""
    import argparse

    import numpy as np

    try:  # NumPy 2 moved the array module (a pickle written by either names its own)
        from numpy._core.multiarray import _reconstruct
    except ImportError:
        from numpy.core.multiarray import _reconstruct
    dtypes = {type(np.dtype(t)) for t in ("uint8", "uint32", "int64", "float32", "float64", "bool")}
    return [argparse.Namespace, _reconstruct, np.ndarray, np.dtype, *sorted(dtypes, key=str)]


def safe_torch_load(
    path: str | Path, *, trust: bool = False, map_location: str = "cpu", data: bytes | None = None
) -> object:
    """The object saved in ``path`` by ``torch.save``, read without running code from the file.

    ``weights_only=True`` admits tensors, containers and plain Python values, which is all
    that the toolkit's checkpoints and the authors' released ones hold, plus the plain-data classes
    of :func:`plain_data_globals` (a training script's ``argparse.Namespace`` of arguments, NumPy
    arrays such as a saved random state: built from their data alone, no method of the file's
    choosing runs). A file that needs any other global is refused (``trust=True`` loads it anyway,
    as a full pickle). Every failure
    raises :class:`CheckpointError` naming the file. ``data``: the file's bytes, already read
    (:func:`read_checkpoint`), so the file is not read again.
    """
    import io
    import pickle

    import torch

    path = Path(path)
    if data is None:
        _check_checkpoint_file(path)
    try:
        source = path if data is None else io.BytesIO(data)
        if trust:
            return torch.load(source, map_location=map_location, weights_only=False)
        with torch.serialization.safe_globals(plain_data_globals()):
            return torch.load(source, map_location=map_location, weights_only=True)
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


@dataclass(frozen=True)
class CheckpointFile:
    """A checkpoint read once: its file, the SHA-256 of its bytes and what ``torch.load`` made of them.

    A run needs all three (which protocol the file is for, the fingerprint of its results, the
    weights); reading the file once for all of them also makes them agree when the file is
    replaced while the run starts.
    """

    path: Path
    sha256: str
    content: object


def read_checkpoint(path: str | Path, *, trust: bool = False) -> CheckpointFile:
    """Read the checkpoint file ``path`` once (see :func:`safe_torch_load`; the same errors)."""
    path = Path(path)
    _check_checkpoint_file(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise CheckpointError(f"checkpoint {path} could not be read ({exc.strerror or exc})") from None
    content = safe_torch_load(path, trust=trust, data=data)
    return CheckpointFile(path=path, sha256=hashlib.sha256(data).hexdigest(), content=content)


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


# --- reading a folder the user supplies ---------------------------------------------------------

MAX_INPUT_BYTES = 1 << 30
"""The default cap of one read through :func:`open_inside` (1 GiB); readers of small files pass less."""

_FILE_KINDS = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


class InputFileError(ValueError):
    """A file of a user-supplied folder that the reading rule refuses (:func:`checked_inside`).

    ``path``: the file as named (``root / relative``); ``reason``: why, in a few words (what a page
    shows in place of the file); ``detail``: the rest of the message (the link's target, the size).
    """

    def __init__(self, path: str | Path, reason: str, detail: str = "") -> None:
        self.path = path
        self.reason = reason
        self.detail = detail
        super().__init__(f"{path}: {reason}{detail}: refused")

    def __reduce__(self) -> tuple:  # the three arguments, not the message (worker errors are pickled)
        return type(self), (self.path, self.reason, self.detail)


def _file_kind(mode: int) -> str:
    return next((name for test, name in _FILE_KINDS if test(mode)), "not a regular file")


def _link_on_the_way(root: Path, parts: tuple[str, ...]) -> Path | None:
    """The first symbolic link among ``root / parts[:1]``, ``root / parts[:2]``, ... (None: none)."""
    path = root
    for part in parts:
        path = path / part
        if path.is_symlink():
            return path
    return None


def checked_inside(root: str | Path, relative: str | Path, *, max_bytes: int | None = MAX_INPUT_BYTES) -> Path:
    """The real path of the file ``root / relative`` once the reading rule admits it; nothing is read.

    The rule for every file read through a folder the user supplies (a result folder of ``supbench
    run``, a dataroot), where the folder may come from a tarball or another machine:

    * ``relative`` must stay inside ``root`` as written: not absolute, no ``..`` above it;
    * symbolic links are followed only while they stay inside ``root``: a link (the file itself or
      any folder on the way) that resolves outside ``root`` is refused, so nothing outside the
      folder is ever read through it (links inside it, and a ``root`` that is itself a link, are fine);
    * only a regular file: a folder, FIFO, socket or device is refused (a FIFO would hang the reader);
    * at most ``max_bytes`` bytes (None: no cap).

    A refusal raises :class:`InputFileError` naming ``root / relative`` and why; a missing file
    raises ``FileNotFoundError`` naming it. Readers that parse the file use :func:`open_inside` or
    :func:`read_bytes_inside` (which check the opened file again); a reader that must hand a path to
    a library checks it here first, which leaves a window only to a concurrent local writer.
    """
    root = Path(root)
    named = root / relative
    rel = str(relative).replace("\\", "/")
    norm = os.path.normpath(rel)
    if os.path.isabs(rel) or norm == ".." or norm.startswith("../") or "\0" in rel:
        raise InputFileError(named, "a path out of the folder", f" ({str(relative)!r} leaves {root})")
    real_root = os.path.realpath(root)
    real = os.path.realpath(root / norm)
    if os.path.commonpath([real_root, real]) != real_root:
        link = _link_on_the_way(root, Path(norm).parts)
        via = "" if link is None or link == named else f"through the symbolic link {link}, "
        raise InputFileError(named, "a symbolic link out of the folder", f" ({via}to {real}, outside {root})")
    try:
        st = os.stat(real)
    except FileNotFoundError:
        raise FileNotFoundError(errno.ENOENT, "no such file", str(named)) from None
    except OSError as exc:  # a link loop, a folder without permission
        raise InputFileError(named, "cannot be examined", f" ({exc.strerror or exc})") from None
    _check_stat(named, st, max_bytes)
    return Path(real)


def _check_stat(named: Path, st: os.stat_result, max_bytes: int | None) -> None:
    if not stat.S_ISREG(st.st_mode):
        raise InputFileError(named, f"not a regular file ({_file_kind(st.st_mode)})")
    if max_bytes is not None and st.st_size > max_bytes:
        raise InputFileError(named, "over the size limit", f" ({st.st_size} bytes, more than {max_bytes})")


@contextlib.contextmanager
def open_inside(
    root: str | Path, relative: str | Path, *, max_bytes: int | None = MAX_INPUT_BYTES
) -> Iterator[BinaryIO]:
    """The file ``root / relative`` opened for reading in binary, under the rule of :func:`checked_inside`.

    The resolved file is opened without following a last link (``O_NOFOLLOW``) and without waiting
    on a FIFO (``O_NONBLOCK``), and the opened file is checked again (a regular file, at most
    ``max_bytes``), so a file swapped after the check is refused too. :func:`read_bytes_inside`
    also caps what it reads from a file that grows while it is read.
    """
    named = Path(root) / relative
    real = checked_inside(root, relative, max_bytes=max_bytes)
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(real, flags)
    except FileNotFoundError:
        raise FileNotFoundError(errno.ENOENT, "no such file", str(named)) from None
    except OSError as exc:  # ELOOP: it became a link since the check
        raise InputFileError(named, "cannot be opened", f" ({exc.strerror or exc})") from None
    fh = os.fdopen(fd, "rb")
    try:
        _check_stat(named, os.fstat(fd), max_bytes)
        yield fh
    finally:
        fh.close()


def read_bytes_inside(root: str | Path, relative: str | Path, *, max_bytes: int | None = MAX_INPUT_BYTES) -> bytes:
    """The bytes of ``root / relative`` under the rule of :func:`checked_inside`: never more than
    ``max_bytes`` of them (a file that grew past the cap while it was read is refused)."""
    with open_inside(root, relative, max_bytes=max_bytes) as fh:
        data = fh.read() if max_bytes is None else fh.read(max_bytes + 1)
    if max_bytes is not None and len(data) > max_bytes:
        raise InputFileError(Path(root) / relative, "over the size limit", f" (more than {max_bytes} bytes)")
    return data


def iter_files_inside(
    root: str | Path,
    folder: str | Path = ".",
    pattern: str = "*",
    *,
    max_bytes: int | None = MAX_INPUT_BYTES,
    on_refused: Callable[[InputFileError], None] | None = None,
) -> list[Path]:
    """The entries of ``root / folder`` whose names match ``pattern`` (not recursive), sorted, as paths
    ``root / folder / name``, each admitted by :func:`checked_inside`; a missing folder has none.

    ``folder`` itself must resolve inside ``root`` (a folder linked to another place is refused as
    a whole). A refused entry raises :class:`InputFileError`, or, with ``on_refused``, is passed to it
    and left out: a reader that skips what it cannot use still names it.
    """
    root = Path(root)
    base = root / folder
    if not base.is_dir() and not base.is_symlink():
        return []
    real_root, real_base = os.path.realpath(root), os.path.realpath(base)
    if os.path.commonpath([real_root, real_base]) != real_root:
        link = _link_on_the_way(root, Path(os.path.normpath(str(folder))).parts)
        via = "" if link in (None, base) else f"through the symbolic link {link}, "
        raise InputFileError(base, "a symbolic link out of the folder", f" ({via}to {real_base}, outside {root})")
    found = []
    for path in sorted(base.glob(pattern)):
        try:
            checked_inside(root, path.relative_to(root), max_bytes=max_bytes)
        except InputFileError as exc:
            if on_refused is None:
                raise
            on_refused(exc)
            continue
        except FileNotFoundError:  # a dangling link, or removed since the listing
            if on_refused is None:
                raise
            on_refused(InputFileError(path, "a link to nothing, or removed while listed"))
            continue
        found.append(path)
    return found


# --- image files -------------------------------------------------------------------------------

_JPEG_START, _JPEG_END = b"\xff\xd8", b"\xff\xd9"
_PNG_START = b"\x89PNG\r\n\x1a\n"


def image_truncation(data: bytes) -> str | None:
    """Why the JPEG or PNG bytes ``data`` are not a whole file, or None when they are (or are neither).

    Decoders fill a truncated JPEG's missing rows with grey and return it as an image, so a cut
    file (a copy that stopped, a full disk) would be masked and curated as if it were whole. A
    whole JPEG ends with its end-of-image marker (within the last bytes: some writers pad), a
    whole PNG with its ``IEND`` chunk. Inside JPEG entropy-coded data a 0xFF byte is always
    followed by 0x00, so the marker cannot appear there by chance.
    """
    if data.startswith(_JPEG_START):
        if data.rfind(_JPEG_END, max(0, len(data) - 32)) == -1:
            return f"truncated JPEG ({len(data)} bytes, no end-of-image marker)"
    elif data.startswith(_PNG_START):
        if b"IEND" not in data[-12:]:
            return f"truncated PNG ({len(data)} bytes, no IEND chunk)"
    return None
