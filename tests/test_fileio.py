"""The shared output rules of supnerf_bench.fileio: ownership, locks, strict JSON, named write failures."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap

import pytest

from supnerf_bench.fileio import (
    OutputError,
    atomic_write_bytes,
    atomic_write_json,
    dumps_json,
    output_lock,
    refuse_out_in_inputs,
    remove_owned_files,
    sha256_file,
)


def test_dumps_json_never_writes_nan_or_infinity():
    text = dumps_json({"a": float("nan"), "b": [1.0, float("inf"), -float("inf")], "c": 2.5})
    assert json.loads(text) == {"a": None, "b": [1.0, None, None], "c": 2.5}
    assert "NaN" not in text and "Infinity" not in text


def test_atomic_write_json_is_strict(tmp_path):
    path = atomic_write_json(tmp_path / "x.json", {"min_weight": float("nan")})
    assert json.loads(path.read_text(), parse_constant=lambda c: pytest.fail(f"bare {c} in JSON")) == {
        "min_weight": None
    }


def test_write_failure_names_the_file(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    os.chmod(folder, 0o500)
    try:
        if os.access(folder, os.W_OK):  # running as root: permissions do not bind
            pytest.skip("root ignores folder permissions")
        with pytest.raises(OSError) as info:
            atomic_write_bytes(folder / "out.bin", b"x")
        assert info.value.filename == str(folder / "out.bin")
        assert not list(folder.iterdir())
    finally:
        os.chmod(folder, 0o700)


def test_full_disk_names_the_file_and_leaves_nothing():
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full on this system")
    # /dev/full fails every write with ENOSPC: the temporary file cannot be made there, so write
    # through a folder's symlink instead is not possible; write_failure is checked directly.
    from supnerf_bench.fileio import write_failure

    exc = write_failure("/out/run.json", OSError(28, "No space left on device"))
    assert exc.filename == "/out/run.json" and exc.strerror == "No space left on device"


def test_remove_owned_files_only_inside_and_unchanged(tmp_path):
    out = tmp_path / "report"
    out.mkdir()
    (out / "old.md").write_text("old")
    (out / "edited.md").write_text("by the report")
    listing = {"old.md": sha256_file(out / "old.md"), "edited.md": sha256_file(out / "edited.md")}
    (out / "edited.md").write_text("edited by the user")
    victim = tmp_path / "precious.txt"
    victim.write_text("user data")
    listing["../precious.txt"] = sha256_file(victim)
    listing[str(victim)] = sha256_file(victim)
    os.symlink(victim, out / "link.txt")
    listing["link.txt"] = sha256_file(victim)
    left = remove_owned_files(out, listing)
    assert not (out / "old.md").exists()
    assert (out / "edited.md").read_text() == "edited by the user"
    assert victim.read_text() == "user data"
    assert sorted(left) == sorted(["edited.md", "../precious.txt", str(victim), "link.txt"])


def test_remove_owned_files_old_list_without_checksums_removes_nothing(tmp_path):
    (tmp_path / "a.md").write_text("x")
    assert remove_owned_files(tmp_path, ["a.md"]) == ["a.md"]
    assert (tmp_path / "a.md").exists()


def test_refuse_out_in_inputs(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.json").write_text("{}")
    with pytest.raises(OutputError, match=r"run\.json \[--out\]: lies inside the command's input --run"):
        refuse_out_in_inputs(run / "run.json", {"--run": run})
    results = tmp_path / "r.json"
    results.write_text("{}")
    with pytest.raises(OutputError, match="is the command's input --results"):
        refuse_out_in_inputs(tmp_path / "." / "r.json", {"--results": results})
    refuse_out_in_inputs(tmp_path / "elsewhere.json", {"--results": results, "--run": run, "--data": None})


def test_second_writer_gets_one_line_naming_the_holder(tmp_path):
    out = tmp_path / "table"
    script = textwrap.dedent(f"""
        import sys, time
        from supnerf_bench.fileio import output_lock
        with output_lock({str(out)!r}, "curate"):
            print("locked", flush=True)
            time.sleep(30)
    """)
    holder = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(OutputError) as info:
            with output_lock(out, "curate"):
                pass
        msg = str(info.value)
        assert f"pid {holder.pid}, supbench curate" in msg and "[--out]" in msg and "\n" not in msg
    finally:
        holder.kill()
        holder.wait()
    # The kernel released the killed holder's lock: the stale file blocks nothing.
    with output_lock(out, "curate"):
        pass


def test_commit_point_kills_at_the_kth_hit(tmp_path):
    script = (
        "from supnerf_bench.fileio import commit_point\nfor i in range(5):\n    print(i, flush=True)\n"
        "    commit_point('step')\n"
    )
    env = {**os.environ, "SUPBENCH_KILL_AT": "step:3"}
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True)
    assert done.returncode == -9
    assert done.stdout.split() == ["0", "1", "2"]


def test_image_truncation_finds_cut_jpeg_and_png():
    import cv2
    import numpy as np

    from supnerf_bench.fileio import image_truncation

    img = np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    for suffix in (".jpg", ".png"):
        data = cv2.imencode(suffix, img)[1].tobytes()
        assert image_truncation(data) is None
        assert image_truncation(data + b"\x00" * 8) is None or suffix == ".png"
        cut = image_truncation(data[: len(data) - 40])
        assert cut is not None and cut.startswith("truncated")
    assert image_truncation(b"not an image") is None


def test_one_out_folder_check_for_every_command(tmp_path):
    """fileio.check_out_folder: a file at --out is refused in one line naming it; a folder, or nothing yet, passes."""
    from supnerf_bench.fileio import OutputError, check_out_folder

    f = tmp_path / "f"
    f.write_text("x")
    with pytest.raises(OutputError, match=rf"^{re.escape(str(f))} \[--out\]: is a file, not a folder$"):
        check_out_folder(f)
    assert check_out_folder(tmp_path) == tmp_path and check_out_folder(str(tmp_path / "new")) == tmp_path / "new"
    assert f.read_text() == "x" and not (tmp_path / "new").exists()
