"""Tables built from buffers equal pyarrow's own conversion, and never import pandas."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pyarrow as pa
import pytest

from supnerf_bench.arrow_rows import RowValueError, table_from_rows
from supnerf_bench.curation.schema import OBJECT_SCHEMA, rows_to_table

EVERY_TYPE = pa.schema(
    [
        pa.field("name", pa.string(), nullable=False),
        pa.field("note", pa.string()),
        pa.field("blob", pa.binary(), nullable=False),
        pa.field("flag", pa.bool_()),
        pa.field("i32", pa.int32()),
        pa.field("i64", pa.int64(), nullable=False),
        pa.field("f32", pa.float32()),
        pa.field("f64", pa.float64(), nullable=False),
        pa.field("hw", pa.list_(pa.int32(), 2), nullable=False),
        pa.field("pose", pa.list_(pa.float64(), 3)),
        pa.field("points", pa.list_(pa.float32()), nullable=False),
        pa.field("maybe", pa.list_(pa.float64())),
    ],
    metadata={"k": "v"},
)


def every_type_rows(n: int, seed: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n):
        null = i % 3 == 1  # every nullable field null in a third of the rows
        rows.append(
            {
                "name": f"obj-{i}-é",
                "note": None if null else f"n{i}",
                "blob": bytes(rng.integers(0, 256, size=int(rng.integers(0, 9)), dtype=np.uint8)),
                "flag": None if null else bool(i % 2),
                "i32": None if null else int(rng.integers(-(2**31), 2**31 - 1)),
                "i64": int(rng.integers(-(2**62), 2**62)),
                "f32": None if null else float(rng.normal()),
                "f64": float(rng.normal()),
                "hw": [int(rng.integers(1, 2000)), int(rng.integers(1, 2000))],
                "pose": None if null else rng.normal(size=3).tolist(),
                "points": rng.normal(size=int(rng.integers(0, 7))).tolist(),
                "maybe": None if null else rng.normal(size=int(rng.integers(0, 4))).tolist(),
            }
        )
    return rows


@pytest.mark.parametrize("n", [0, 1, 2, 7, 50])
def test_a_table_from_buffers_equals_pyarrows_conversion_nulls_included(n):
    rows = every_type_rows(n, seed=n)
    ours = table_from_rows(rows, EVERY_TYPE)
    ours.validate(full=True)
    assert ours.schema.equals(EVERY_TYPE, check_metadata=True)
    assert ours.equals(pa.Table.from_pylist(rows, schema=EVERY_TYPE))
    if n == 7:
        assert ours.column("note").null_count == 2 and ours.column("pose").to_pylist()[1] is None
        assert ours.column("hw").to_pylist() == [r["hw"] for r in rows]


def test_numpy_values_are_taken_like_python_ones():
    schema = pa.schema([pa.field("x", pa.float64()), pa.field("v", pa.list_(pa.float32(), 3))])
    rows = [{"x": np.float32(0.5), "v": np.arange(3, dtype=np.float64)}, {"x": 2, "v": [1, 2, 3]}]
    ours = table_from_rows(rows, schema)
    assert ours.to_pylist() == [{"x": 0.5, "v": [0.0, 1.0, 2.0]}, {"x": 2.0, "v": [1.0, 2.0, 3.0]}]


def test_the_object_table_is_built_from_buffers_as_pyarrow_builds_it():
    rng = np.random.default_rng(0)
    rows = []
    for i in range(5):
        row = {}
        for f in OBJECT_SCHEMA:
            t = f.type
            if f.nullable and i == 2:
                row[f.name] = None
            elif t == pa.string():
                row[f.name] = f"{f.name}-{i}"
            elif t == pa.binary():
                row[f.name] = bytes([i, 255, 0])
            elif pa.types.is_fixed_size_list(t):
                vals = rng.normal(size=t.list_size) * 100
                row[f.name] = [int(v) for v in vals] if pa.types.is_integer(t.value_type) else vals.tolist()
            elif pa.types.is_list(t):
                row[f.name] = rng.normal(size=3 * i).tolist()
            elif pa.types.is_integer(t):
                row[f.name] = int(rng.integers(0, 1000))
            else:
                row[f.name] = float(rng.normal())
        rows.append(row)
    assert rows_to_table(rows).equals(pa.Table.from_pylist(rows, schema=OBJECT_SCHEMA))


def test_building_and_writing_the_object_table_imports_no_pandas(tmp_path):
    code = (
        "import sys\n"
        "import pyarrow.parquet as pq\n"
        "from supnerf_bench.curation.schema import OBJECT_SCHEMA, rows_to_table\n"
        "row = {f.name: None for f in OBJECT_SCHEMA if f.nullable}\n"
        "row.update(dataset='nuscenes', split='val', object_id='a', instance_id='b', frame_id='f', camera='c',\n"
        "    image_path='p', image_hw=[2, 3], K=[0.0] * 9, R_o2c=[0.0] * 9, T_o2c=[0.0] * 3, wlh=[1.0] * 3,\n"
        "    box2d_gt=[0.0] * 4, box2d_mask=[0.0] * 4, mask_iou=0.5, mask_area=3, mask_fill=0.1, mask_score=0.9,\n"
        "    distance=2.0, num_lidar_in_mask=4, crop_box=[0, 0, 2, 2], rgb_png=b'x', occ_png=b'y', lidar_uvz=[1.0])\n"
        f"pq.write_table(rows_to_table([row]), {str(tmp_path / 't.parquet')!r})\n"
        "print('pandas' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


@pytest.mark.parametrize(
    "column, value, why",
    [
        ("name", None, r"column 'name', row 1: None in a field declared not null"),
        ("hw", None, r"column 'hw', row 1: None"),
        ("name", 7, r"column 'name', row 1: int value in a string column"),
        ("blob", "text", r"column 'blob', row 1: str value in a binary column"),
        ("f64", "1.5", r"column 'f64' \(double\): values that are not numbers"),
        ("i64", [1, 2], r"column 'i64' \(int64\)"),
        ("hw", [1, 2, 3], r"column 'hw', row 1: \[1, 2, 3\] is not a list of 2 numbers"),
        ("pose", [1.0, 2.0], r"column 'pose', row 1: .* is not a list of 3 numbers"),
        ("pose", 5.0, r"column 'pose', row 1: 5.0 is not a list of 3"),
        ("points", [1.0, "x"], r"column 'points' .*not numbers"),
    ],
)
def test_a_value_its_column_cannot_hold_is_refused_naming_the_column(column, value, why):
    rows = every_type_rows(3, seed=1)
    rows[1][column] = value
    with pytest.raises(RowValueError, match=why):
        table_from_rows(rows, EVERY_TYPE)


def test_a_type_not_built_here_falls_back_to_pyarrows_conversion():
    schema = pa.schema([pa.field("t", pa.timestamp("s")), pa.field("x", pa.int64())])
    rows = [{"t": 0, "x": 1}, {"t": None, "x": 2}]
    assert table_from_rows(rows, schema).equals(pa.Table.from_pylist(rows, schema=schema))
