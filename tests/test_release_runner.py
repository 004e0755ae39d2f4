"""``supbench run --protocol release``: the authors' checkpoints end to end on the embedded world."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from supnerf_bench.cli import main as cli_main
from supnerf_bench.models.data import ObjectTable
from supnerf_bench.protocols.release import default_steps, row_to_full_inputs
from supnerf_bench.run.driver import run_benchmark

from .release_support import release_checkpoint


def _quiet(_m: str) -> None:
    pass


def _results(out):
    t = pq.ParquetDataset(str(out / "results")).read().to_pandas()
    return t.sort_values(["object_id", "iteration"]).reset_index(drop=True)


def test_default_record_reaches_the_papers_loop_indices():
    # SUP-NeRF: FF is loop index 3, index 4 + k follows k steps; the paper's 20it and 50it are
    # indices 20 and 50, i.e. 16 and 46 steps. AutoRF steps from index 0.
    assert default_steps("supnerf") == (46, (0, 16, 46))
    assert default_steps("autorfmix") == (50, (0, 20, 50))


def test_full_size_inputs_rebuilt_from_a_row(nuscenes_table):
    table = ObjectTable(nuscenes_table)
    r = table.rows[0]
    image, occ, depth = row_to_full_inputs(table, 0)
    h, w = r["image_hw"]
    assert image.shape == (h, w, 3) and occ.shape == (h, w) and depth.shape == (h, w)
    rgb, occ_crop = table.crops(0)
    x0, y0, x1, y1 = r["crop_box"]
    # Inside the crop (and the image), the labels map 0 -> -1, 1 -> 1, 2 -> 0; outside, -1.
    xs, ys = max(x0, 0), max(y0, 0)
    assert occ[ys, xs] == {0: -1.0, 1: 1.0, 2: 0.0}[int(occ_crop[ys - y0, xs - x0])]
    # The whole target mask lies inside the crop: none of it is lost.
    assert int((occ == 1).sum()) == int((occ_crop == 1).sum()) == r["mask_area"]
    assert (occ[: max(y0, 0)] == -1.0).all() and (image[: max(y0, 0)] == 1.0).all()
    uvz = np.asarray(r["lidar_uvz"]).reshape(-1, 3)
    assert (depth > 0).sum() == len({(int(u), int(v)) for u, v, _ in uvz})
    u, v, z = uvz[np.argmin(uvz[:, 2])]
    assert depth[int(v), int(u)] == pytest.approx(z)


@pytest.mark.slow
def test_release_checkpoint_runs_end_to_end_and_batches_like_single_objects(nuscenes_table, tmp_path, capsys):
    # One thread, as each worker of the default run below has: the convolutions' sums depend on it.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        _release_end_to_end(nuscenes_table, tmp_path, capsys)
    finally:
        torch.set_num_threads(threads)


def _release_end_to_end(nuscenes_table, tmp_path, capsys) -> None:
    ckpt = release_checkpoint("supnerf")
    out = tmp_path / "b2"
    code = cli_main(
        [
            "run",
            "--method",
            "supnerf",
            "--data",
            str(nuscenes_table),
            "--checkpoint",
            str(ckpt),
            "--out",
            str(out),
            "--limit",
            "2",
            "--iters",
            "1",
            "--record",
            "0,1",
            "--batch-size",
            "2",
            "--workers",
            "1",  # one process, so the two objects share one batch (the CPU default runs one per core)
            "--quiet",
        ]
    )
    printed = capsys.readouterr().out
    assert code == 0 and "release loop index 5" in printed
    run = json.loads((out / "run.json").read_text())
    assert run["protocol"] == "release" and run["release_iterations"] == {"0": 3, "1": 5}
    assert run["batch_size"] == 2 and run["objects_this_run"] == 2
    assert run["seconds_per_object"] == pytest.approx(run["seconds"] / 2)
    a = _results(out)
    assert list(a.release_iteration) == [3, 5, 3, 5] and set(a.protocol) == {"release"}
    # seconds: the time up to each recorded iteration (FF's row before the step's), never the total.
    ff, last = a[a.iteration == 0].seconds.to_numpy(), a[a.iteration == 1].seconds.to_numpy()
    assert (0 < ff).all() and (ff < last).all() and (last <= run["seconds"] / 2 + 1e-6).all()
    # The paper's PSNR sums the channels: 10 log10(3) = 4.77 dB below the per-channel mean.
    assert np.allclose(a.psnr - a.psnr_release, 10 * np.log10(3), atol=1e-3)
    run_benchmark(
        "supnerf",
        nuscenes_table,
        ckpt,
        tmp_path / "b1",
        iters=1,
        record=(0, 1),
        limit=2,
        batch_size=1,
        progress=False,
        log=_quiet,
    )
    b = _results(tmp_path / "b1")
    # No --workers on a CPU: the release runs one process of one thread per core, one object each.
    from supnerf_bench.run.driver import available_cores

    run_b = json.loads((tmp_path / "b1" / "run.json").read_text())
    assert run_b["config"]["common"]["workers"] == available_cores()
    for col in ("psnr", "psnr_release", "rot_error_deg", "trans_error_m", "depth_error_sum", "depth_error_release"):
        assert np.allclose(a[col], b[col], rtol=1e-6, atol=1e-6, equal_nan=True), col
    # The report puts the paper's conventions beside the paper's rows and says so.
    assert cli_main(["report", "--results", str(out), "--out", str(tmp_path / "rep"), "--format", "md"]) == 0
    page = (tmp_path / "rep" / "README.md").read_text()
    assert "SUP-NeRF [release protocol]" in page and "channel-summed squared error" in page


def test_protocol_options_that_do_not_fit_the_checkpoint(nuscenes_table, tmp_path, capsys):
    ckpt = release_checkpoint("autorfmix")
    out = tmp_path / "run"
    for extra, expect in (
        (["--method", "supnerf"], "a autorfmix checkpoint, not supnerf"),
        (["--method", "autorf", "--protocol", "toolkit"], "runs with --protocol release"),
        (["--method", "autorf", "--sampling", "box"], "--sampling: an option of the toolkit"),
    ):
        code = cli_main(
            ["run", "--data", str(nuscenes_table), "--checkpoint", str(ckpt), "--out", str(out), "--quiet", *extra]
        )
        err = capsys.readouterr().err
        assert code == 2 and expect in err, err
        assert not out.exists()
