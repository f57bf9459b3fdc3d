"""Shared by the analysis tests: the small part and batch sizes, and a bit-for-bit table comparison."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

# Small parts and batches, so that part edges, warm-up frames and partial batches are all crossed.
SMALL = dict(part_frames=7, batch_size=3)


def same_table(path_a, path_b) -> bool:
    """Two tables with the same schema and metadata and the same values bit for bit (NaN = NaN,
    which Arrow's own `equals` does not grant)."""
    a, b = pq.read_table(path_a), pq.read_table(path_b)
    if not a.schema.equals(b.schema, check_metadata=True) or a.num_rows != b.num_rows:
        return False
    for name in a.column_names:
        x, y = a.column(name), b.column(name)
        if pa.types.is_floating(x.type):
            if not np.array_equal(x.to_numpy(), y.to_numpy(), equal_nan=True):
                return False
        elif x.to_pylist() != y.to_pylist():
            return False
    return True
