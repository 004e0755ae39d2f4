"""Arrow tables from rows of Python values, built column by column from buffers.

pyarrow's own conversion of Python values (``Table.from_pylist``, ``pa.array`` of a list or even of a
NumPy array) asks its pandas shim whether a value is a pandas object, which imports pandas: 0.25 s of
every process that writes a table, most of it in commands that need no pandas at all (``supbench
curate`` writes the object table and nothing else). Built from buffers, a column never reaches that
probe. The table equals ``pa.Table.from_pylist(rows, schema=schema)`` (``tests/test_arrow_rows.py``);
a type this module does not build falls back to that.

Types built here: strings and binaries, booleans, signed integers and floats, and fixed-size or
variable lists of integers or floats. ``None`` is a null where the field is nullable; in a field
declared not null it raises, naming the column and the row.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pyarrow as pa

_NUMERIC = {
    pa.int8(): np.int8,
    pa.int16(): np.int16,
    pa.int32(): np.int32,
    pa.int64(): np.int64,
    pa.float32(): np.float32,
    pa.float64(): np.float64,
}
_OFFSETS_LIMIT = 2**31 - 1  # string, binary and list offsets are int32


class RowValueError(ValueError):
    """A row's value that its column's type cannot hold."""


def table_from_rows(rows: Sequence[dict], schema: pa.Schema) -> pa.Table:
    """A table of ``schema`` holding ``rows`` (each a dict with every field's name)."""
    if not all(_buildable(f.type) for f in schema):
        return pa.Table.from_pylist(list(rows), schema=schema)
    columns = [column_from_values([r[f.name] for r in rows], f) for f in schema]
    return pa.Table.from_arrays(columns, schema=schema)


def _buildable(t: pa.DataType) -> bool:
    if t in _NUMERIC or t in (pa.string(), pa.binary(), pa.bool_()):
        return True
    if pa.types.is_fixed_size_list(t) or pa.types.is_list(t):
        return t.value_type in _NUMERIC
    return False


def column_from_values(values: list, field: pa.Field) -> pa.Array:
    """One column: ``values [n]`` as an array of ``field.type``."""
    n = len(values)
    valid = np.fromiter((v is not None for v in values), dtype=bool, count=n)
    nulls = n - int(valid.sum())
    if nulls and not field.nullable:
        row = int(np.flatnonzero(~valid)[0])
        raise RowValueError(f"column {field.name!r}, row {row}: None in a field declared not null")
    validity = pa.py_buffer(np.packbits(valid, bitorder="little")) if nulls else None
    t = field.type
    present = [v for v in values if v is not None] if nulls else values
    try:
        if t in _NUMERIC or t == pa.bool_():
            return _scalars(present, valid, t, validity, nulls)
        if t in (pa.string(), pa.binary()):
            return _binaries(values, t, validity, nulls, field.name)
        if pa.types.is_fixed_size_list(t):
            return _fixed_lists(values, present, valid, t, validity, nulls, field.name)
        return _lists(values, t, validity, nulls)
    except RowValueError:
        raise
    except (TypeError, ValueError) as exc:  # NumPy's: a ragged list, an object that is no number
        raise RowValueError(f"column {field.name!r} ({t}): {exc}") from None


def _scatter(present: np.ndarray, valid: np.ndarray, nulls: int) -> np.ndarray:
    """``present [m, ...]`` placed at the valid rows of ``[n, ...]`` (zeros under the nulls)."""
    if not nulls:
        return present
    out = np.zeros((len(valid),) + present.shape[1:], dtype=present.dtype)
    out[valid] = present
    return out


def _scalars(present: list, valid: np.ndarray, t: pa.DataType, validity, nulls: int) -> pa.Array:
    if t == pa.bool_():
        if any(not isinstance(v, (bool, np.bool_)) for v in present):
            raise ValueError("a value that is not a boolean")
        bits = _scatter(np.asarray(present, dtype=bool).reshape(-1), valid, nulls)
        return pa.Array.from_buffers(t, len(valid), [validity, pa.py_buffer(np.packbits(bits, bitorder="little"))])
    data = _numbers(present, _NUMERIC[t]).reshape(-1)
    if data.shape[0] != len(present):
        raise ValueError("a value that is not a single number")
    return pa.Array.from_buffers(t, len(valid), [validity, pa.py_buffer(_scatter(data, valid, nulls))], nulls)


def _numbers(values: list, dtype: type) -> np.ndarray:
    """``values`` (numbers, or equal-length lists of numbers) as ``dtype``; anything else is refused,
    strings too (NumPy would parse ``"1.5"``, pyarrow refuses it)."""
    arr = np.asarray(values)
    if arr.dtype.kind not in "biuf":
        raise ValueError(f"values that are not numbers ({arr.dtype}), e.g. {values[0]!r}")
    return np.ascontiguousarray(arr, dtype=dtype)


def _binaries(values: list, t: pa.DataType, validity, nulls: int, name: str) -> pa.Array:
    want = str if t == pa.string() else (bytes, bytearray, memoryview)
    parts = []
    for i, v in enumerate(values):
        if v is None:
            parts.append(b"")
            continue
        if not isinstance(v, want):
            raise RowValueError(f"column {name!r}, row {i}: {type(v).__name__} value in a {t} column")
        parts.append(v.encode("utf-8") if isinstance(v, str) else bytes(v))
    offsets = np.zeros(len(values) + 1, dtype=np.int64)
    np.cumsum([len(p) for p in parts], out=offsets[1:])
    if offsets[-1] > _OFFSETS_LIMIT:
        raise RowValueError(f"column {name!r}: {offsets[-1]} bytes, more than a {t} column holds")
    buffers = [validity, pa.py_buffer(offsets.astype(np.int32)), pa.py_buffer(b"".join(parts))]
    return pa.Array.from_buffers(t, len(values), buffers, nulls)


def _fixed_lists(
    values: list, present: list, valid: np.ndarray, t: pa.DataType, validity, nulls: int, name: str
) -> pa.Array:
    k = t.list_size
    for i, v in enumerate(values):
        if v is not None and (not hasattr(v, "__len__") or isinstance(v, (str, bytes)) or len(v) != k):
            raise RowValueError(f"column {name!r}, row {i}: {v!r} is not a list of {k} numbers")
    data = _numbers(present, _NUMERIC[t.value_type])
    if present and data.ndim != 2:
        raise ValueError(f"lists holding values that are not numbers, e.g. {present[0]!r}")
    data = _scatter(data.reshape(len(present), k), valid, nulls).reshape(-1)
    child = pa.Array.from_buffers(t.value_type, data.shape[0], [None, pa.py_buffer(data)])
    return pa.Array.from_buffers(t, len(valid), [validity], nulls, children=[child])


def _lists(values: list, t: pa.DataType, validity, nulls: int) -> pa.Array:
    dtype = _NUMERIC[t.value_type]
    arrays = [_numbers(v, dtype).reshape(-1) for v in values if v is not None]
    lengths = np.fromiter((0 if v is None else len(v) for v in values), dtype=np.int64, count=len(values))
    if sum(a.shape[0] for a in arrays) != int(lengths.sum()):
        raise ValueError("a list holding a value that is not a single number")
    offsets = np.zeros(len(values) + 1, dtype=np.int64)
    np.cumsum(lengths, out=offsets[1:])
    if offsets[-1] > _OFFSETS_LIMIT:
        raise ValueError(f"{offsets[-1]} values, more than a list column holds")
    data = np.concatenate(arrays) if arrays else np.zeros(0, dtype=dtype)
    child = pa.Array.from_buffers(t.value_type, data.shape[0], [None, pa.py_buffer(data)])
    offsets_buffer = pa.py_buffer(offsets.astype(np.int32))
    return pa.Array.from_buffers(t, len(values), [validity, offsets_buffer], nulls, children=[child])
