#!/usr/bin/env python3
"""Writes the Parquet fixtures checkup's reader is tested against, with an independent writer
(pyarrow), and the CSV twin of the same table.

    pip install pyarrow pandas
    python3 tools/parquet_fixtures.py      # writes tests/fixtures/pyarrow_run*.parquet and .csv

The table: `time` (float64, 0.01 s steps) and five channels of different stored types (float32,
int64, uint16, int8, uint32 above 2^31), 20 rows. One file as pandas writes it by default
(snappy, dictionary encoding, nullable columns without nulls, the pandas schema in the
metadata) in row groups of 7 rows; one with zstd, data page v2 and no dictionary.
"""
import os

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

OUT = os.path.join(os.path.dirname(__file__), "..", "tests", "fixtures")

n = 20
i = np.arange(n)
df = pd.DataFrame(
    {
        "time": i * 0.01,
        "a": np.sin(i * 0.3).astype(np.float32),
        "b": (i * 1000 - 7000).astype(np.int64),
        "c": (i * 3000).astype(np.uint16),
        "d": (i % 5 - 2).astype(np.int8),
        "e": (2**31 + i * 7).astype(np.uint32),
    }
)
table = pa.Table.from_pandas(df, preserve_index=False)
pq.write_table(table, os.path.join(OUT, "pyarrow_run.parquet"), row_group_size=7, compression="snappy")
pq.write_table(
    table,
    os.path.join(OUT, "pyarrow_run_zstd_v2.parquet"),
    compression="zstd",
    data_page_version="2.0",
    use_dictionary=False,
)
# The CSV twin: every value printed exactly (float32 channels through their float64 value).
with open(os.path.join(OUT, "pyarrow_run.csv"), "w") as fh:
    fh.write(",".join(df.columns) + "\n")
    for r in range(n):
        fh.write(",".join(repr(float(df[c].iloc[r])) if df[c].dtype.kind == "f" else str(int(df[c].iloc[r])) for c in df.columns) + "\n")
print("pyarrow", pa.__version__, "->", os.path.abspath(OUT))
