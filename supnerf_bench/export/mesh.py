"""``supbench export --format mesh``: the decoder's surface of chosen objects of a run, as meshes.

For each chosen object of a ``supbench run`` folder and one recorded iteration, the refined shape
code gives the decoder's density; the surface is the iso-surface ``sigma = level`` (density per
metre) found by marching cubes (PyMCubes) on a grid in the object frame, in metres. Vertex colours
come from the texture branch at the vertices, looking at each vertex along its inward normal (the
colour a camera facing the surface there would see; the decoder's colour depends on the view).
The mesh is written with trimesh as ``mesh.ply`` and ``mesh.glb``, in the object frame (x forward,
y left, z up, origin at the box centre), or placed by the refined pose in the camera frame, or in
the dataset's global frame through the object table's ``world_from_camera``.

How each model family maps object-frame metres to its decoder's input (read from the renderers):

* toolkit (:mod:`supnerf_bench.models.rendering`, :func:`~supnerf_bench.models.decoder.normalise_points`):
  ``x = p / |wlh|``, view directions in the object frame;
* release (:func:`supnerf_bench.models.release.rendering.to_decoder_frame`): ``x = (-p_y, p_x, p_z) / |wlh|``,
  directions permuted the same way; its colour head has no sigmoid, so colours are clipped to [0, 1].

The grid covers the region the run's renderer ever samples, and the density is 0 beyond it: the
ball of radius ``|wlh| / 2`` (toolkit ``sphere`` and ``packed`` sampling, and the release, whose
samples along a ray always include that ball), or the box (``--sampling box``), or the box scaled by
``1 + support_margin`` times the support window (a model trained with ``render.support: box``). A
layer of empty cells around the grid closes every surface.

Outputs (``--out DIR``): ``DIR/<object>/mesh.ply``, ``mesh.glb`` and, with ``--turntable N``,
``turntable.png`` and ``turntable.gif`` (:mod:`supnerf_bench.export.turntable`); ``DIR/export.json``
last (the run, its ``run.json`` SHA-256, the options, each file's SHA-256), written atomically. The
folder follows docs/bad-input.md#outputs-own-their-files: one writer (``output_lock``), never inside
an input, only files listed in ``export.json`` and unchanged since are replaced; an export of other
inputs into the same folder needs ``--overwrite``.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from supnerf_bench import __version__
from supnerf_bench.export.detections import ExportError, iteration_label, parse_iteration, read_run, run_table
from supnerf_bench.fileio import (
    atomic_write_bytes,
    atomic_write_text,
    check_out_folder,
    output_lock,
    refuse_out_in_inputs,
    remove_owned_files,
    sha256_file,
)
from supnerf_bench.protocols.base import ObjectField

FRAMES = ("object", "camera", "world")
EXPORT_INDEX = "export.json"
MESH_EXTRA_HINT = "pip install 'supnerf-bench[mesh]' (PyMCubes and trimesh)"
# Chosen objects when neither --objects nor --max-objects is given.
DEFAULT_LIMIT = 3
# The iso-density of the surface, per metre: a 33 cm slab of it absorbs 1 - e^-1 (63 %) of a ray. The demo
# checkpoints reach 6-8 /m inside a car and ~0 away from it (measured on 4 nuScenes-synth objects); where a
# field's density rises slowly, --level moves the surface.
DEFAULT_LEVEL = 3.0
DEFAULT_RESOLUTION = 64
MESH_TABLE_COLUMNS = ["object_id", "dataset", "wlh", "world_from_camera"]


def mesh_libraries() -> tuple[object, object]:
    """``(mcubes, trimesh)``; one line naming the extra when they are not installed."""
    try:
        import mcubes
        import trimesh
    except ImportError as exc:
        raise ExportError(f"--format mesh needs {exc.name}: {MESH_EXTRA_HINT}") from None
    return mcubes, trimesh


# --- the surface of a density ---------------------------------------------------------------------


DensityFn = Callable[[np.ndarray], np.ndarray]  # points [P, 3] (metres, object frame) -> sigma [P] >= 0


@dataclass(frozen=True)
class Surface:
    """A triangle surface: ``vertices [V, 3]`` float64 (metres), ``faces [F, 3]`` int64 (outward winding)."""

    vertices: np.ndarray
    faces: np.ndarray


def extract_surface(
    density: DensityFn,
    half_extent: np.ndarray,
    resolution: int,
    level: float,
    chunk: int = 65536,
) -> Surface:
    """The iso-surface ``density = level`` on a grid over the box ``|p_a| <= half_extent_a``.

    The grid has ``resolution`` cells along the longest axis and the same step ``h`` on every axis;
    one extra layer of points of density 0 on every side closes surfaces that reach the grid's
    edge. Marching cubes interpolates linearly along cell edges, so a vertex lies within ``h`` of
    the true surface (within ``O(h^2)`` for a smooth density).

    Args:
        density: evaluates ``sigma [P]`` at object-frame points ``[P, 3]`` (metres).
        half_extent: ``[3]`` half sizes of the grid's box along x, y, z (metres, > 0).
        resolution: cells along the longest axis (>= 2).
        level: the iso-density (> 0).
        chunk: points per call of ``density``.

    Returns:
        :class:`Surface` in object-frame metres (empty arrays when nothing exceeds ``level``).
    """
    mcubes, _ = mesh_libraries()
    half = np.asarray(half_extent, dtype=np.float64)
    h = 2.0 * float(half.max()) / resolution
    counts = np.maximum(np.ceil(2.0 * half / h - 1e-9).astype(int), 1) + 1  # points per axis
    axes = [(np.arange(n) - (n - 1) / 2.0) * h for n in counts]  # centred: symmetric about 0
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    sigma = np.concatenate(
        [np.asarray(density(pts[i : i + chunk]), dtype=np.float64) for i in range(0, len(pts), chunk)]
    )
    field = np.zeros(tuple(counts + 2), dtype=np.float64)  # one empty layer around the grid
    field[1:-1, 1:-1, 1:-1] = sigma.reshape(tuple(counts))
    vertices, faces = mcubes.marching_cubes(field, float(level))
    origin = np.array([a[0] for a in axes]) - h  # the first (padding) point
    return Surface(np.asarray(vertices, dtype=np.float64) * h + origin, np.asarray(faces, dtype=np.int64))


def vertex_normals(surface: Surface) -> np.ndarray:
    """Unit outward normals ``[V, 3]``: area-weighted sums of the faces' normals."""
    v, f = surface.vertices, surface.faces
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # [F, 3], length = 2 area
    out = np.zeros_like(v)
    for k in range(3):
        np.add.at(out, f[:, k], n)
    return out / np.maximum(np.linalg.norm(out, axis=-1, keepdims=True), 1e-12)


# --- the decoders of both families, in object-frame metres ----------------------------------------


def coloured_surface(field: ObjectField, resolution: int, level: float) -> tuple[Surface, np.ndarray]:
    """The surface of ``field`` and its vertex colours ``[V, 3]`` uint8 (viewed along the inward normal)."""
    surface = extract_surface(field.density, field.half_extent, resolution, level)
    if len(surface.faces) == 0:
        return surface, np.zeros((0, 3), dtype=np.uint8)
    normals = vertex_normals(surface)
    rgb = np.concatenate(
        [
            field.colour(surface.vertices[i : i + 65536], -normals[i : i + 65536])
            for i in range(0, len(surface.vertices), 65536)
        ]
    )
    return surface, np.round(np.clip(rgb, 0.0, 1.0) * 255).astype(np.uint8)


def placed(vertices: np.ndarray, R: np.ndarray, T: np.ndarray) -> np.ndarray:
    """``vertices [V, 3]`` moved by the pose ``p' = R p + T`` (``R [3, 3]``, ``T [3]``)."""
    return vertices @ np.asarray(R, dtype=np.float64).reshape(3, 3).T + np.asarray(T, dtype=np.float64)


def mesh_bytes(surface: Surface, colours: np.ndarray, file_type: str) -> bytes:
    """The mesh as ``ply`` (binary) or ``glb`` bytes, with per-vertex RGBA colours."""
    _, trimesh = mesh_libraries()
    mesh = trimesh.Trimesh(surface.vertices, surface.faces, process=False)
    if len(surface.vertices) == 0:  # an empty surface: no colour attribute to write
        return mesh.export(file_type=file_type)
    rgba = np.concatenate([colours, np.full((len(colours), 1), 255, dtype=np.uint8)], axis=1)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=rgba)
    return mesh.export(file_type=file_type)


# --- the run folder: model, objects, iteration ------------------------------------------------------


@dataclass
class MeshExportOptions:
    """What ``supbench export --format mesh`` exports (the options that decide the files)."""

    objects: tuple[str, ...] | None = None  # object ids; None: the first ones (sorted) of the run
    limit: int | None = None  # at most this many (default DEFAULT_LIMIT when objects is None)
    iteration: str | int | None = None  # a recorded iteration (FF, 20, 50it); None: the last recorded
    frame: str = "object"
    resolution: int = DEFAULT_RESOLUTION
    level: float = DEFAULT_LEVEL
    turntable: int = 0  # views of the turntable (0: none)

    def check(self) -> None:
        """Range checks of the options, one line naming the option."""
        if self.frame not in FRAMES:
            raise ExportError(f"--frame {self.frame!r}: one of {', '.join(FRAMES)}")
        if not 8 <= self.resolution <= 512:
            raise ExportError(f"--resolution {self.resolution}: the grid's cells along the longest axis, 8 to 512")
        if not (math.isfinite(self.level) and self.level > 0):
            raise ExportError(f"--level {self.level}: a density per metre, finite and > 0")
        if self.limit is not None and self.limit < 1:
            raise ExportError(f"--max-objects {self.limit}: at least 1")
        if self.turntable != 0 and not 2 <= self.turntable <= 120:
            raise ExportError(f"--turntable {self.turntable}: 0 (none) or 2 to 120 views")


def run_checkpoint(run: Path, info: dict, settings: dict, checkpoint: str | Path | None) -> tuple[Path, bytes]:
    """The checkpoint the run evaluated (``run.json``'s, or ``checkpoint``), checked by its SHA-256, and
    its bytes (read once: the hash and the weights come from the same read)."""
    from supnerf_bench.protocols.base import checkpoint_path

    given = checkpoint if checkpoint is not None else info.get("checkpoint")
    if not given:
        raise ExportError(f"{run / 'run.json'}: names no checkpoint; pass --checkpoint FILE")
    path = checkpoint_path(given)
    if not path.is_file():
        raise ExportError(f"checkpoint {path} (of {run / 'run.json'}): not found; pass --checkpoint FILE if it moved")
    want = settings.get("checkpoint_sha256")
    data = path.read_bytes()
    if hashlib.sha256(data).hexdigest() != want:
        raise ExportError(
            f"checkpoint {path}: not the checkpoint {run} evaluated (its SHA-256 differs from "
            f"{run / 'run_settings.json'}'s checkpoint_sha256 {str(want)[:12]}...): the codes would be decoded by "
            "other weights"
        )
    return path, data


def run_protocol(settings: dict):
    """The protocol a run folder's settings name (built in, or its plugin method's own)."""
    from supnerf_bench.protocols.registry import protocol_named

    try:
        return protocol_named(str(settings.get("protocol")), settings.get("method"))
    except ValueError as exc:
        raise ExportError(f"run_settings.json: {exc}") from None


def load_decoder(path: Path, protocol, trust: bool = False, data: bytes | None = None):
    """The network of a checkpoint for ``protocol``, in float32 on the CPU, read safely (``data``: the
    file's bytes, already read)."""
    from supnerf_bench.fileio import CheckpointError, CheckpointFile, safe_torch_load

    try:
        loaded = None
        if data is not None:
            content = safe_torch_load(path, trust=trust, data=data)
            loaded = CheckpointFile(path=path, sha256=hashlib.sha256(data).hexdigest(), content=content)
        return protocol.load_model(path, trust=trust, loaded=loaded)
    except CheckpointError as exc:
        raise ExportError(str(exc)) from None
    except NotImplementedError as exc:  # a method (a plugin's, say) without a field to export
        raise ExportError(f"--format mesh: {exc}") from None


def choose_objects(run: Path, recorded_ids: list[str], options: MeshExportOptions) -> list[str]:
    """The object ids to export, in the order given (``--objects``) or sorted, cut to ``--max-objects``."""
    known = set(recorded_ids)
    if options.objects:
        unknown = [o for o in options.objects if o not in known]
        if unknown:
            some = ", ".join(sorted(known)[:3])
            raise ExportError(
                f"--objects: {unknown[0]!r} is not an object of {run} ({len(known)} objects, e.g. {some})"
            )
        chosen = list(dict.fromkeys(options.objects))
    else:
        chosen = sorted(known)
    limit = options.limit if options.limit is not None else (None if options.objects else DEFAULT_LIMIT)
    return chosen[:limit] if limit is not None else chosen


def object_folder(object_id: str) -> str:
    """The folder name of an object inside the export (as the runner names its renders)."""
    safe = object_id.replace("/", "_").replace("\\", "_")
    if safe in ("", ".", ".."):
        raise ExportError(f"object id {object_id!r}: cannot name a folder")
    return safe


# --- the export -------------------------------------------------------------------------------------


def _previous_index(out: Path) -> dict | None:
    path = out / EXPORT_INDEX
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None
    return data if isinstance(data, dict) and isinstance(data.get("files"), dict) else None


def _check_ownership(out: Path, names: list[str], previous: dict | None, inputs: dict, overwrite: bool) -> None:
    """Refuse an export of other inputs without ``overwrite``, and replacing a file the export did not write.

    Ours: a file the previous index lists with its SHA-256, or, where the previous export did not finish
    (its index says ``complete: false``), one it was about to write (``pending``): a killed export never
    wedges its folder.
    """
    from supnerf_bench.fileio import OutputError, owns_file

    if previous is not None and previous.get("inputs") != inputs and not overwrite:
        before = previous.get("inputs") or {}
        changed = sorted(k for k in set(before) | set(inputs) if before.get(k) != inputs.get(k))
        raise OutputError(
            f"{out / EXPORT_INDEX} [--out]: holds an export of other inputs (differs in {', '.join(changed)}): "
            "pass --overwrite to replace it, or choose another --out"
        )
    # An export's index always records the SHA-256: a name listed without one is not the export's.
    listed = {k: v for k, v in (previous or {}).get("files", {}).items() if isinstance(v, str)}
    pending = set((previous or {}).get("pending", [])) if (previous or {}).get("complete") is False else set()
    for name in names + [EXPORT_INDEX]:
        dst = out / name
        if not dst.exists() and not dst.is_symlink():
            continue
        if name == EXPORT_INDEX and previous is not None:
            continue
        if not owns_file(out, name, listed, pending):
            raise OutputError(
                f"{dst} [--out]: not a file an earlier export wrote here (or changed since), and the export would "
                "replace it: move it away, or choose another --out"
            )


@dataclass
class MeshExportPlan:
    """What an export reads and decides before it writes: the run's protocol and network, the iteration,
    the objects (their table rows, codes and poses at it) and the inputs that decide the files."""

    protocol: Any
    model: Any
    k: int
    chosen: list[str]
    rows: dict
    codes: dict
    poses: dict
    table_dir: Path
    checkpoint: Path
    sampling: str
    inputs: dict
    method: str | None


def plan_mesh_export(
    run: Path,
    out: Path,
    options: MeshExportOptions,
    data: str | Path | None,
    checkpoint: str | Path | None,
    trust: bool,
) -> MeshExportPlan:
    """Read and check everything an export needs (nothing is written): see :func:`export_meshes`."""
    import pyarrow.compute as pc

    from supnerf_bench.run.folder import read_result_parts, result_parts

    info, settings, results = read_run(run)
    protocol = run_protocol(settings)
    recorded = sorted(set(results.column("iteration").to_pylist()))
    k = recorded[-1] if options.iteration is None else parse_iteration(options.iteration)
    if k not in recorded:
        raise ExportError(
            f"--iteration {options.iteration}: {run} did not record iteration {k}; it recorded "
            f"{', '.join(iteration_label(x) for x in recorded)}"
        )
    full = read_result_parts(result_parts(run), ["object_id", "iteration", "shape_code", "texture_code"])
    at_k = {r["object_id"]: r for r in full.filter(pc.equal(full.column("iteration"), k)).to_pylist()}
    poses = {r["object_id"]: r for r in results.filter(pc.equal(results.column("iteration"), k)).to_pylist()}
    chosen = choose_objects(run, sorted(at_k), options)
    table_dir, _, rows = run_table(run, info, settings, data, MESH_TABLE_COLUMNS)
    refuse_out_in_inputs(out, {"the run's object table": table_dir})
    ckpt, ckpt_bytes = run_checkpoint(run, info, settings, checkpoint)
    if checkpoint is None:
        refuse_out_in_inputs(out, {"the run's checkpoint": ckpt})
    for oid in chosen:
        _check_object(run, table_dir, oid, rows, poses, options.frame, k)
    # What decides the files (a rerun with the same inputs is the same export; paths may be spelled otherwise).
    inputs = {
        "run_json_sha256": sha256_file(run / "run.json"),
        "checkpoint_sha256": settings.get("checkpoint_sha256"),
        "objects": chosen,
        "iteration": k,
        **{f: v for f, v in asdict(options).items() if f in ("frame", "resolution", "level", "turntable")},
    }
    model = load_decoder(ckpt, protocol, trust, ckpt_bytes)
    sampling = settings.get("sampling") or "sphere"
    return MeshExportPlan(
        protocol, model, k, chosen, rows, at_k, poses, table_dir, ckpt, sampling, inputs, info.get("method")
    )


def _check_object(run: Path, table_dir: Path, oid: str, rows: dict, poses: dict, frame: str, k: int) -> None:
    """One chosen object: in the table, placeable in ``frame``, with a finite pose at iteration ``k``."""
    if oid not in rows:
        raise ExportError(f"{run / 'results'}: object {oid!r} is not in the object table {table_dir}")
    if frame == "world" and rows[oid]["world_from_camera"] is None:
        raise ExportError(
            f"--frame world: {table_dir} [{oid}]: no world_from_camera (the {rows[oid]['dataset']} table "
            "places no camera in a global frame); use --frame camera or object"
        )
    pose = np.concatenate([poses[oid]["R_o2c"], poses[oid]["T_o2c"]])
    if frame != "object" and not np.all(np.isfinite(pose)):
        raise ExportError(f"{run / 'results'} [{oid}, iteration {k}]: the refined pose is not finite")


def export_object(plan: MeshExportPlan, oid: str, options: MeshExportOptions, out: Path, log) -> tuple[dict, dict]:
    """Write one object's mesh (and turntable) under ``out``; its index entry and ``{file: SHA-256}``."""
    row, res = plan.rows[oid], plan.codes[oid]
    wlh = np.asarray(row["wlh"], dtype=np.float64)
    field = plan.protocol.field(plan.model, res["shape_code"], res["texture_code"], wlh, plan.sampling)
    surface, colours = coloured_surface(field, options.resolution, options.level)
    if len(surface.faces) == 0:
        log(f"note: {oid}: no density above {options.level}/m at iteration {plan.k}: an empty mesh")
    R, T = np.reshape(plan.poses[oid]["R_o2c"], (3, 3)), np.asarray(plan.poses[oid]["T_o2c"])
    if options.frame == "world":
        from supnerf_bench.geometry import pose_in_frame

        # Object to world: the table's camera placement after the refined object-to-camera pose.
        R, T = pose_in_frame(np.reshape(row["world_from_camera"], (4, 4)), R, T)
    vertices = surface.vertices if options.frame == "object" else placed(surface.vertices, R, T)
    framed = Surface(vertices, surface.faces)
    folder = object_folder(oid)
    entry = {
        "object_id": oid,
        "folder": folder,
        "vertices": int(len(vertices)),
        "faces": int(len(surface.faces)),
        "bounds": [vertices.min(0).tolist(), vertices.max(0).tolist()] if len(vertices) else None,
        "wlh": wlh.tolist(),
        "grid_region": field.region,
    }
    (out / folder).mkdir(exist_ok=True)
    files: dict[str, str] = {}
    for name, ftype in (("mesh.ply", "ply"), ("mesh.glb", "glb")):
        atomic_write_bytes(out / folder / name, mesh_bytes(framed, colours, ftype))
        files[f"{folder}/{name}"] = sha256_file(out / folder / name)
    if options.turntable:
        from supnerf_bench.export.turntable import render_turntable, write_turntable

        codes = (res["shape_code"], res["texture_code"])
        views = render_turntable(plan.model, plan.protocol, *codes, wlh, options.turntable, sampling=plan.sampling)
        for name, data_bytes in write_turntable(views).items():
            atomic_write_bytes(out / folder / name, data_bytes)
            files[f"{folder}/{name}"] = sha256_file(out / folder / name)
        entry["turntable_views"] = options.turntable
    log(f"{oid}: {entry['vertices']} vertices, {entry['faces']} faces -> {out / folder}")
    return entry, files


def export_meshes(
    run: str | Path,
    out: str | Path,
    options: MeshExportOptions | None = None,
    *,
    data: str | Path | None = None,
    checkpoint: str | Path | None = None,
    overwrite: bool = False,
    trust_checkpoint: bool = False,
    log: Callable[[str], None] = print,
) -> dict:
    """Export meshes (and turntables) of chosen objects of ``run`` into the folder ``out``.

    ``data``/``checkpoint`` override the paths recorded in ``run.json`` (moved inputs); both are
    checked to be what the run used. Returns the index written to ``out/export.json``. While it writes,
    the index says ``complete: false`` and lists the files it is about to write (``pending``), so a
    killed export is resumed by the same command (no ``--overwrite`` needed) instead of refused.
    """
    options = options or MeshExportOptions()
    options.check()
    run, out = Path(run), check_out_folder(out)
    refuse_out_in_inputs(out, {"--run": run, "--data": data, "--checkpoint": checkpoint})
    mesh_libraries()
    plan = plan_mesh_export(run, out, options, data, checkpoint, trust_checkpoint)
    out.mkdir(parents=True, exist_ok=True)
    with output_lock(out, "export"):
        previous = _previous_index(out)
        turntable = ["turntable.png", "turntable.gif"] if options.turntable else []
        planned = [f"{object_folder(o)}/{name}" for o in plan.chosen for name in ["mesh.ply", "mesh.glb"] + turntable]
        _check_ownership(out, planned, previous, plan.inputs, overwrite)
        old = (previous or {}).get("files", {})
        pending = sorted(set(planned) | set((previous or {}).get("pending", [])))
        files = {n: d for n, d in old.items() if n in planned}
        _write_index(out, {"complete": False, "inputs": plan.inputs, "files": files, "pending": pending})
        remove_owned_files(out, {n: d for n, d in old.items() if n not in planned})
        objects: list[dict] = []
        for oid in plan.chosen:
            entry, written = export_object(plan, oid, options, out, log)
            objects.append(entry)
            files.update(written)
        index = _mesh_index(plan, run, options, objects, files)
        _write_index(out, index)
    return index


def _write_index(out: Path, index: dict) -> None:
    atomic_write_text(out / EXPORT_INDEX, json.dumps(index, indent=1, sort_keys=True) + "\n")


def _mesh_index(plan: MeshExportPlan, run: Path, options: MeshExportOptions, objects: list, files: dict) -> dict:
    """The finished export's ``export.json``."""
    return {
        "complete": True,
        "format": "mesh",
        "run": str(run),
        "inputs": plan.inputs,
        "protocol": plan.protocol.name,
        "method": plan.method,
        "iteration_name": iteration_label(plan.k),
        "data": str(plan.table_dir),
        "checkpoint": str(plan.checkpoint),
        "frame_note": {
            "object": "object frame: x forward, y left, z up, origin at the box centre, metres",
            "camera": "camera frame (OpenCV: x right, y down, z forward) by the refined R_o2c, T_o2c",
            "world": "the dataset's global frame: world_from_camera of the object table times the refined pose",
        }[options.frame],
        "surface": f"iso-surface sigma = {options.level}/m (marching cubes, PyMCubes), {options.resolution} cells "
        "along the longest axis; vertex colours: the texture branch viewed along the inward normal",
        "objects": objects,
        "files": dict(sorted(files.items())),
        "toolkit_version": __version__,
    }
