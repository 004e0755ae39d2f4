"""The object table (SPEC 4.3): one explicit Arrow schema for every dataset and every shard.

Row = one object view. Geometry follows :mod:`supnerf_bench.geometry`: ``R_o2c``
(3x3 row-major) and ``T_o2c`` (box centre, metres) map the object (box) frame,
x forward / y left / z up, into the OpenCV camera frame of ``K`` (3x3 row-major).
2D boxes are ``x0, y0, x1, y1`` in full-image pixels; ``box2d_mask`` is the box of the
target mask that the rules tested (the recipe's ``mask_box``: the detector's box where the
masks source has one, else the mask's extent), ``mask_area`` the target mask's pixel count,
``mask_fill`` that count over ``box2d_mask``'s area. ``crop_box`` is the square
ROI cut from the image (it may reach outside the image; outside pixels are black,
0 in every channel, in ``rgb_png`` and 2, unknown, in ``occ_png``: nothing was observed
there). ``occ_png`` values: 0 background, 1 foreground (target mask), 2 unknown (any
other instance, and outside the image). ``lidar_uvz`` holds
the lidar points inside the box (its bottom 10 % removed) and inside the target
mask, as full-image pixel ``u, v`` and camera z-depth, flattened ``[N * 3]``.
``world_from_camera`` (4x4 row-major, nullable) places the camera in the dataset's global
frame where the dataset has one (nuScenes, Waymo): detections in global coordinates are
matched through it.
"""

from __future__ import annotations

import pyarrow as pa

from supnerf_bench.arrow_rows import table_from_rows

f32 = pa.float32()
f64 = pa.float64()


def _fixed(t: pa.DataType, n: int) -> pa.DataType:
    return pa.list_(t, n)


OBJECT_SCHEMA = pa.schema(
    [
        pa.field("dataset", pa.string(), nullable=False),
        pa.field("split", pa.string(), nullable=False),
        pa.field("object_id", pa.string(), nullable=False),
        pa.field("instance_id", pa.string(), nullable=False),
        pa.field("ann_token", pa.string()),
        pa.field("frame_id", pa.string(), nullable=False),
        pa.field("camera", pa.string(), nullable=False),
        pa.field("image_path", pa.string(), nullable=False),
        pa.field("image_hw", _fixed(pa.int32(), 2), nullable=False),
        pa.field("K", _fixed(f64, 9), nullable=False),
        pa.field(
            "world_from_camera", pa.list_(f64)
        ),  # 16 values or null (fixed-size lists with nulls do not read back)
        pa.field("R_o2c", _fixed(f64, 9), nullable=False),
        pa.field("T_o2c", _fixed(f64, 3), nullable=False),
        pa.field("wlh", _fixed(f64, 3), nullable=False),
        pa.field("box2d_gt", _fixed(f64, 4), nullable=False),
        pa.field("box2d_mask", _fixed(f64, 4), nullable=False),
        pa.field("mask_iou", f64, nullable=False),
        pa.field("mask_area", pa.int64(), nullable=False),
        pa.field("mask_fill", f64, nullable=False),
        pa.field("mask_score", f64, nullable=False),
        pa.field("distance", f64, nullable=False),
        pa.field("num_lidar_in_mask", pa.int64(), nullable=False),
        pa.field("visibility", pa.int32()),
        pa.field("occlusion", pa.int32()),
        pa.field("truncation", f64),
        pa.field("crop_box", _fixed(pa.int32(), 4), nullable=False),
        pa.field("rgb_png", pa.binary(), nullable=False),
        pa.field("occ_png", pa.binary(), nullable=False),
        pa.field("lidar_uvz", pa.list_(f32), nullable=False),
    ],
    metadata={"supnerf_bench.table": "object", "supnerf_bench.schema_version": "1"},
)


def empty_table() -> pa.Table:
    return OBJECT_SCHEMA.empty_table()


def rows_to_table(rows: list[dict]) -> pa.Table:
    """Build a table of ``rows`` cast to :data:`OBJECT_SCHEMA` (a missing or extra column raises)."""
    names = OBJECT_SCHEMA.names
    for i, r in enumerate(rows):
        if set(r) != set(names):
            raise ValueError(
                f"row {i} columns differ from the schema: "
                f"missing {sorted(set(names) - set(r))}, extra {sorted(set(r) - set(names))}"
            )
    return table_from_rows(rows, OBJECT_SCHEMA)  # from buffers: pyarrow's conversion imports pandas
