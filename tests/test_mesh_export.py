"""``supbench export --format mesh``: known surfaces from known densities, and meshes of a real run."""

from __future__ import annotations

import io
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

pytest.importorskip("mcubes")
trimesh = pytest.importorskip("trimesh")

from supnerf_bench.cli import main as cli_main  # noqa: E402
from supnerf_bench.export.detections import ExportError  # noqa: E402
from supnerf_bench.export.mesh import (  # noqa: E402
    MeshExportOptions,
    export_meshes,
    extract_surface,
)
from supnerf_bench.export.turntable import orbit_poses, render_turntable, write_turntable  # noqa: E402
from supnerf_bench.protocols.registry import protocol_named  # noqa: E402
from supnerf_bench.protocols.release_fields import release_field  # noqa: E402
from supnerf_bench.protocols.toolkit_fields import toolkit_field  # noqa: E402
from supnerf_bench.run.driver import run_benchmark  # noqa: E402

LEVEL = 10.0
SLOPE = 200.0  # density per metre gained per metre inside the surface


def _quiet(_m: str) -> None:
    pass


def _mesh(surface):
    return trimesh.Trimesh(surface.vertices, surface.faces, process=False)


# --- known answers: a sphere and a box ------------------------------------------------------------


@pytest.mark.parametrize("resolution", [32, 64])
def test_a_sphere_density_gives_the_spheres_area_volume_and_bounds(resolution):
    r = 0.8  # metres, in a grid over [-1, 1]^3
    half = np.full(3, 1.0)
    h = 2.0 / resolution

    # Density crosses LEVEL on the sphere |p| = r (softplus-like: never negative).
    def density(p):
        return np.maximum(LEVEL + SLOPE * (r - np.linalg.norm(p, axis=-1)), 0.0)

    mesh = _mesh(extract_surface(density, half, resolution, LEVEL))
    assert mesh.is_watertight and mesh.volume > 0  # closed, and wound outward
    # Tolerance from the grid step: every facet is a chord of the sphere with edges of at most
    # sqrt(3) h, so it lies at most 3 h^2 / (8 r) inside; area and volume then fall short by at
    # most ~ 3 * 3 h^2 / (8 r^2) ~ 1.1 (h / r)^2 relatively; the linear interpolation of |p| along
    # an edge adds an error of the same order. Allowed: 2 (h / r)^2 (1.2 % at 32 cells, 0.3 % at 64;
    # measured: 0.4 % and 0.1 % for the volume).
    tol = 2.0 * (h / r) ** 2
    assert abs(mesh.area / (4 * math.pi * r**2) - 1) < tol
    assert abs(mesh.volume / (4 / 3 * math.pi * r**3) - 1) < tol
    # Vertices lie on the sphere up to the interpolation error; the bounds are +-r within it.
    assert np.allclose(mesh.bounds, [[-r] * 3, [r] * 3], atol=h * h / r)
    assert np.abs(np.linalg.norm(mesh.vertices, axis=-1) - r).max() < h * h / r


def test_a_box_density_gives_the_boxs_bounds_and_volume():
    half_box = np.array([0.9, 0.43, 0.31])  # not on grid points: the crossings are interpolated
    resolution = 48
    grid_half = np.array([1.0, 0.6, 0.5])
    h = 2.0 / resolution

    def density(p):
        inside = (half_box - np.abs(p)).min(axis=-1)  # signed distance to the nearest face, inside > 0
        return np.maximum(LEVEL + SLOPE * inside, 0.0)

    mesh = _mesh(extract_surface(density, grid_half, resolution, LEVEL))
    assert mesh.is_watertight
    # Along a cell edge that crosses one face the density is linear: the vertices lie on the face.
    assert np.allclose(mesh.bounds, [-half_box, half_box], atol=1e-9)
    # Marching cubes cuts the edges and corners of the box by at most one cell: the volume lies
    # between the box and the box shrunk by h along each edge's two faces (12 edges x h^2 / 2 x length).
    exact = float(np.prod(2 * half_box))
    edge_cut = 4 * (2 * half_box).sum() * h * h / 2
    assert exact - edge_cut <= mesh.volume <= exact + 1e-9


def test_no_density_above_the_level_gives_an_empty_surface():
    surface = extract_surface(lambda p: np.zeros(len(p)), np.ones(3), 16, LEVEL)
    assert surface.vertices.shape == (0, 3) and surface.faces.shape[0] == 0


def test_both_decoder_families_are_read_in_object_frame_metres():
    """A toolkit decoder sees ``p / |wlh|``, the release ``(-p_y, p_x, p_z) / |wlh|``: checked on the
    points each decoder is called with."""
    from supnerf_bench.models.methods import get_method
    from supnerf_bench.models.model import ObjectReconstructor
    from supnerf_bench.models.release import build_release_model

    wlh = np.array([1.8, 4.5, 1.5])
    diag = float(np.linalg.norm(wlh))
    p = np.array([[0.5, 0.25, -0.1]])
    seen = {}

    tk = ObjectReconstructor(get_method("supnerf", preset="demo")).eval()

    def spy_density(x, code, index=None):
        seen["toolkit"] = x.clone()
        return torch.zeros(x.shape[:-1]), None

    tk.decoder.density = spy_density
    toolkit_field(tk, np.zeros(128), np.zeros(128), wlh, "sphere").density(p)
    assert np.allclose(seen["toolkit"][0].numpy(), p / diag, atol=1e-6)

    rel = build_release_model("autorfmix").eval()
    original = rel.decode

    def spy(xyz, *a, **k):
        seen["release"] = xyz.clone()
        return original(xyz, *a, **k)

    rel.decode = spy
    release_field(rel, np.zeros(256), np.zeros(256), wlh).density(p)
    assert np.allclose(seen["release"][:, 0].numpy(), [[-0.25 / diag, 0.5 / diag, -0.1 / diag]], atol=1e-6)


def test_orbit_cameras_look_at_the_centre_from_outside_the_ball():
    R, T, K = orbit_poses(8, radius=2.0, size=64)
    for k in range(8):
        assert np.allclose(R[k] @ R[k].T, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(R[k]), 1.0)
        # The box centre projects to the image centre, in front of the camera.
        assert T[k][2] > 2.0 and np.allclose((K @ T[k])[:2] / T[k][2], [32.0, 32.0])
        # The ball fits: its angular radius is less than the half field of view.
        assert math.asin(2.0 / np.linalg.norm(T[k])) < math.atan(32.0 / K[0, 0])
    # Object z (up) points up in the image (camera -y) for every view.
    assert all((R[k] @ [0, 0, 1.0])[1] < 0 for k in range(8))


# --- a real run ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def toolkit_run(nuscenes_table, tiny_ckpt, tmp_path_factory):
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("mesh-run") / "run"
    run_benchmark(
        "supnerf",
        nuscenes_table,
        tiny_ckpt,
        out,
        iters=2,
        record=(0, 2),
        limit=3,
        batch_size=3,
        progress=False,
        log=_quiet,
    )
    return out


def _bounds_level(run) -> float:
    """A level the tiny (barely trained) decoder crosses inside its ball: its median density there."""
    from supnerf_bench.curation.table import read_object_table
    from supnerf_bench.export.mesh import load_decoder

    info = json.loads((run / "run.json").read_text())
    model = load_decoder(Path(info["checkpoint"]), protocol_named("toolkit"))

    res = pq.ParquetDataset(str(run / "results")).read().to_pylist()
    row = sorted(res, key=lambda r: r["object_id"])[-1]
    wlh = {r["object_id"]: r["wlh"] for r in read_object_table(info["data"], ["object_id", "wlh"]).to_pylist()}
    field = toolkit_field(model, row["shape_code"], row["texture_code"], np.array(wlh[row["object_id"]]), "sphere")
    g = np.linspace(-0.3, 0.3, 9)
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    return float(np.median(field.density(pts)))


def test_export_writes_meshes_in_the_decoders_ball_and_turntables(toolkit_run, tmp_path, capsys):
    out = tmp_path / "meshes"
    level = _bounds_level(toolkit_run)
    args = ["export", "--format", "mesh", "--results", str(toolkit_run), "--out", str(out)]
    args += ["--limit", "2", "--resolution", "24", "--level", f"{level:.6g}", "--turntable", "4"]
    assert cli_main(args) == 0
    index = json.loads((out / "export.json").read_text())
    assert index["inputs"]["iteration"] == 2 and index["iteration_name"] == "2it"  # the last recorded
    assert index["inputs"]["run_json_sha256"] and len(index["objects"]) == 2
    from supnerf_bench.curation.table import read_object_table

    info = json.loads((toolkit_run / "run.json").read_text())
    wlh = {r["object_id"]: r["wlh"] for r in read_object_table(info["data"], ["object_id", "wlh"]).to_pylist()}
    faces = 0
    for entry in index["objects"]:
        folder = out / entry["folder"]
        radius = 0.5 * float(np.linalg.norm(wlh[entry["object_id"]]))
        step = 2 * radius / 24
        for name in ("mesh.ply", "mesh.glb"):
            mesh = trimesh.load(folder / name, force="mesh")
            faces += len(mesh.faces)
            if len(mesh.faces):
                # Inside the ball the renderer samples (|p| <= |wlh| / 2), up to one grid step.
                assert np.linalg.norm(mesh.vertices, axis=-1).max() <= radius + step
                assert mesh.visual.vertex_colors.shape == (len(mesh.vertices), 4)
            assert index["files"][f"{entry['folder']}/{name}"]
        from PIL import Image

        with Image.open(folder / "turntable.gif") as gif:
            assert gif.n_frames == 4
        with Image.open(folder / "turntable.png") as strip:
            assert strip.size == (4 * 96, 96)
    assert faces > 0  # the level lies inside the density's range: some surface exists
    # Rerunning with the same inputs leaves the same files.
    before = (out / "export.json").read_bytes()
    assert cli_main(args) == 0
    assert (out / "export.json").read_bytes() == before


def test_camera_frame_places_the_mesh_by_the_refined_pose(toolkit_run, tmp_path):
    level = _bounds_level(toolkit_run)
    opts = dict(limit=1, resolution=16, level=level, iteration="FF")
    obj = export_meshes(toolkit_run, tmp_path / "o", MeshExportOptions(**opts), log=_quiet)
    cam = export_meshes(toolkit_run, tmp_path / "c", MeshExportOptions(frame="camera", **opts), log=_quiet)
    oid = obj["objects"][0]["object_id"]
    res = [
        r
        for r in pq.ParquetDataset(str(toolkit_run / "results")).read().to_pylist()
        if r["object_id"] == oid and r["iteration"] == 0
    ][0]
    a = trimesh.load(tmp_path / "o" / obj["objects"][0]["folder"] / "mesh.ply", force="mesh").vertices
    b = trimesh.load(tmp_path / "c" / cam["objects"][0]["folder"] / "mesh.ply", force="mesh").vertices
    R, T = np.reshape(res["R_o2c"], (3, 3)), np.asarray(res["T_o2c"])
    assert len(a) and np.allclose(b, a @ R.T + T, atol=1e-4)


def test_world_frame_of_a_nuscenes_run_uses_the_tables_camera_pose(toolkit_run, tmp_path):
    from supnerf_bench.curation.table import read_object_table

    level = _bounds_level(toolkit_run)
    opts = dict(limit=1, resolution=16, level=level)
    cam = export_meshes(toolkit_run, tmp_path / "c", MeshExportOptions(frame="camera", **opts), log=_quiet)
    world = export_meshes(toolkit_run, tmp_path / "w", MeshExportOptions(frame="world", **opts), log=_quiet)
    assert world["inputs"]["frame"] == "world" and "global frame" in world["frame_note"]
    oid = world["objects"][0]["object_id"]
    info = json.loads((toolkit_run / "run.json").read_text())
    rows = read_object_table(info["data"], ["object_id", "world_from_camera"]).to_pylist()
    M = np.reshape(next(r["world_from_camera"] for r in rows if r["object_id"] == oid), (4, 4))
    a = trimesh.load(tmp_path / "c" / cam["objects"][0]["folder"] / "mesh.ply", force="mesh").vertices
    b = trimesh.load(tmp_path / "w" / world["objects"][0]["folder"] / "mesh.ply", force="mesh").vertices
    assert len(a) and np.allclose(b, a @ M[:3, :3].T + M[:3, 3], atol=1e-3)


def test_bad_inputs_name_the_object_the_iteration_and_the_checkpoint(toolkit_run, tmp_path, capsys):
    base = ["export", "--format", "mesh", "--run", str(toolkit_run), "--resolution", "16"]
    assert cli_main(base + ["--objects", "no-such-object", "--out", str(tmp_path / "a")]) == 2
    assert "'no-such-object' is not an object of" in capsys.readouterr().err
    assert cli_main(base + ["--iteration", "20", "--out", str(tmp_path / "b")]) == 2
    assert "did not record iteration 20; it recorded FF, 2it" in capsys.readouterr().err
    assert cli_main(base + ["--frame", "world", "--out", str(toolkit_run / "meshes")]) == 2
    assert "lies inside the command's input --run" in capsys.readouterr().err
    # A changed checkpoint (same path, other bytes) decodes the codes with other weights: refused.
    info = json.loads((toolkit_run / "run.json").read_text())
    moved = tmp_path / "other.pt"
    shutil.copy(info["checkpoint"], moved)
    with open(moved, "ab") as fh:
        fh.write(b"\0")
    assert cli_main(base + ["--checkpoint", str(moved), "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert f"checkpoint {moved}: not the checkpoint" in err and "SHA-256 differs" in err
    with pytest.raises(ExportError, match="--resolution 4"):
        export_meshes(toolkit_run, tmp_path / "d", MeshExportOptions(resolution=4))
    assert not (tmp_path / "a").exists() and not (tmp_path / "c" / "export.json").exists()


def test_an_export_of_other_inputs_needs_overwrite_and_user_files_are_kept(toolkit_run, tmp_path, capsys):
    out = tmp_path / "x"
    base = ["export", "--format", "mesh", "--run", str(toolkit_run), "--resolution", "16", "--out", str(out)]
    assert cli_main(base + ["--limit", "1"]) == 0
    first = json.loads((out / "export.json").read_text())
    assert cli_main(base + ["--limit", "1", "--iteration", "FF"]) == 2
    assert "holds an export of other inputs (differs in iteration)" in capsys.readouterr().err
    assert cli_main(base + ["--limit", "1", "--iteration", "FF", "--overwrite"]) == 0
    assert json.loads((out / "export.json").read_text())["inputs"]["iteration"] == 0
    # A file of the user's where the export would write is never replaced, --overwrite or not.
    folder = out / first["objects"][0]["folder"]
    (folder / "mesh.ply").write_text("mine")
    assert cli_main(base + ["--limit", "1", "--overwrite"]) == 2
    assert "not a file an earlier export wrote here" in capsys.readouterr().err
    assert (folder / "mesh.ply").read_text() == "mine"


def test_a_release_run_exports_a_mesh_and_turntable(nuscenes_table, tmp_path):
    from .release_support import release_checkpoint

    torch.set_num_threads(2)
    ckpt = release_checkpoint("autorfmix")
    run = tmp_path / "rel"
    run_benchmark(
        "autorf", nuscenes_table, ckpt, run, iters=0, record=(0,), limit=1, batch_size=1, progress=False, log=_quiet
    )
    assert json.loads((run / "run.json").read_text())["protocol"] == "release"
    from supnerf_bench.curation.table import read_object_table
    from supnerf_bench.export.mesh import load_decoder

    res = pq.ParquetDataset(str(run / "results")).read().to_pylist()[-1]
    wlh = np.array(
        read_object_table(nuscenes_table, ["object_id", "wlh"]).to_pandas().set_index("object_id").wlh[res["object_id"]]
    )
    model = load_decoder(ckpt, protocol_named("release"))
    field = release_field(model, res["shape_code"], res["texture_code"], wlh)
    g = np.linspace(-0.3, 0.3, 7)
    level = float(np.median(field.density(np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3))))
    out = tmp_path / "m"
    index = export_meshes(run, out, MeshExportOptions(resolution=16, level=max(level, 1e-6)), log=_quiet)
    entry = index["objects"][0]
    mesh = trimesh.load(out / entry["folder"] / "mesh.glb", force="mesh")
    radius = 0.5 * float(np.linalg.norm(wlh))
    assert len(mesh.faces) and np.linalg.norm(mesh.vertices, axis=-1).max() <= radius * (1 + 2 / 16)
    assert index["protocol"] == "release"
    # The release's turntable through its own renderer (small views: a 256-wide decoder on the CPU).
    from PIL import Image

    views = render_turntable(model, protocol_named("release"), res["shape_code"], res["texture_code"], wlh, 3, size=12)
    assert views.shape == (3, 12, 12, 3) and np.isfinite(views).all() and views.std() > 0
    with Image.open(io.BytesIO(write_turntable(views)["turntable.gif"])) as gif:
        assert gif.n_frames == 3


def test_the_report_links_each_exported_object_to_its_mesh_and_turntable(toolkit_run, tmp_path, capsys):
    exp = tmp_path / "exp"
    level = _bounds_level(toolkit_run)
    export_meshes(toolkit_run, exp, MeshExportOptions(limit=1, resolution=12, level=level, turntable=2), log=_quiet)
    oid = json.loads((exp / "export.json").read_text())["objects"][0]["object_id"]
    rep = tmp_path / "rep"
    args = [
        "report",
        "--results",
        str(toolkit_run),
        "--exports",
        str(exp),
        "--out",
        str(rep),
        "--format",
        "md,csv,html",
    ]
    assert cli_main(args) == 0
    page = (rep / "README.md").read_text()
    assert "## Per object" in page and "RE° FF" in page and "PSNR 2it" in page
    row = next(line for line in page.splitlines() if f"`{oid}`" in line)
    assert f"[mesh](../exp/{oid}/mesh.glb)" in row and f"[turntable](../exp/{oid}/turntable.gif)" in row
    assert f'src="../exp/{oid}/turntable.png"' in (rep / "index.html").read_text()
    # The numbers are the run's: RE at FF of the first row equals the results table's.
    res = pq.ParquetDataset(str(toolkit_run / "results")).read().to_pandas()
    re_ff = float(res[(res.object_id == oid) & (res.iteration == 0)].rot_error_deg.iloc[0])
    assert f"| `{oid}` | {re_ff:.1f} |" in row
    csv = next((rep / "tables").glob("objects_*.csv")).read_text()
    assert len(csv.splitlines()) == 1 + res.object_id.nunique()
    # An export of another run is refused by name.
    other = tmp_path / "other"
    shutil.copytree(exp, other)
    index = json.loads((other / "export.json").read_text())
    index["inputs"]["run_json_sha256"] = "0" * 64
    (other / "export.json").write_text(json.dumps(index))
    args[args.index(str(exp))] = str(other)
    assert cli_main(args) == 2
    assert f"--exports {other}: exported from the run" in capsys.readouterr().err


def test_world_frame_without_a_camera_placement_says_so(toolkit_run, tmp_path, monkeypatch):
    """A table that places no camera in a global frame (KITTI's rows: world_from_camera null)."""
    import supnerf_bench.export.mesh as mesh_export

    real = mesh_export.run_table

    def without_world(*args, **kwargs):
        table_dir, manifest, rows = real(*args, **kwargs)
        return table_dir, manifest, {k: {**r, "world_from_camera": None, "dataset": "kitti"} for k, r in rows.items()}

    monkeypatch.setattr(mesh_export, "run_table", without_world)
    with pytest.raises(ExportError, match=r"--frame world: .* no world_from_camera \(the kitti table"):
        export_meshes(toolkit_run, tmp_path / "k", MeshExportOptions(limit=1, frame="world"), log=_quiet)
    assert not (tmp_path / "k").exists()


def test_an_export_killed_after_its_first_mesh_resumes(toolkit_run, tmp_path, monkeypatch):
    """Stopped after one object's files (a kill, a full disk), the folder is not wedged: the same command
    finishes it, without --overwrite, and gives the export an uninterrupted run gives."""
    import supnerf_bench.export.mesh as mesh

    out = tmp_path / "meshes"
    real, done = mesh.export_object, []

    def stop_after_one(plan, oid, options, folder, log):
        if done:
            raise KeyboardInterrupt  # what a kill leaves: the first object's files, an unfinished index
        done.append(oid)
        return real(plan, oid, options, folder, log)

    options = MeshExportOptions(limit=2, resolution=12)
    monkeypatch.setattr(mesh, "export_object", stop_after_one)
    with pytest.raises(KeyboardInterrupt):
        export_meshes(toolkit_run, out, options, log=lambda _m: None)
    assert json.loads((out / "export.json").read_text())["complete"] is False
    monkeypatch.setattr(mesh, "export_object", real)
    resumed = export_meshes(toolkit_run, out, options, log=lambda _m: None)
    whole = export_meshes(toolkit_run, tmp_path / "whole", options, log=lambda _m: None)
    assert resumed["complete"] and resumed["files"] == whole["files"]
