"""Parquet output (pyarrow): the same rows and column types as the CSV (the default), read back by pandas when it
is installed, else by pyarrow; the CSV is also parsed by pyarrow's own CSV reader as an independent check."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from floorjax import sweep
from floorjax.sweep.table import read_table

pa = pytest.importorskip("pyarrow", reason="Parquet output needs pyarrow (the parquet extra)")
pq = pytest.importorskip("pyarrow.parquet")
pacsv = pytest.importorskip("pyarrow.csv")

sys.path.insert(0, str(Path(__file__).parent))
import test_sweep as T  # noqa: E402


def test_parquet_and_csv_have_the_same_rows_and_schema(tmp_path):
    out = tmp_path / "t.csv"
    grid = {"threshold": [0.2, 0.7], "mode": ["gt", "lt"], "pool": [1, 2]}
    res = sweep.run_sweep(T.threshold_stage(), T.tiny_frames(n=3), grid, out=out, parquet=True, progress=False,
                          vmap_block=(2, 2))
    pfile = out.with_suffix(".parquet")
    assert out.is_file() and pfile.is_file()
    schema = pq.read_schema(pfile)
    want = {"config": pa.int64(), "frame": pa.string(), "threshold": pa.float64(), "mode": pa.string(),
            "pool": pa.int64(), "metric": pa.string(), "value": pa.float64()}
    assert {f.name: f.type for f in schema} == want
    assert schema.names == list(res.table.columns)
    # independent parse of the CSV bytes by pyarrow's reader, typed by the Parquet schema
    from_csv = pacsv.read_csv(out, convert_options=pacsv.ConvertOptions(column_types=schema))
    from_parquet = pq.read_table(pfile)
    assert from_csv.schema.remove_metadata() == from_parquet.schema.remove_metadata()
    assert from_csv.to_pylist() == from_parquet.to_pylist()
    assert len(from_parquet) == len(res.table) == 8 * 3 * 4
    # the helper reads both files into the same frame (pandas when installed, else pyarrow)
    a, b = read_table(out), read_table(pfile)
    try:
        import pandas as pd
    except ImportError:
        assert a.schema.remove_metadata() == b.schema.remove_metadata() and a.to_pylist() == b.to_pylist()
    else:
        pd.testing.assert_frame_equal(a, b)
        assert list(a.dtypes) == list(pd.read_parquet(pfile).dtypes)
    values = np.asarray(from_parquet.column("value").to_pylist())
    np.testing.assert_array_equal(values, [r[-1] for r in res.table.rows])


def test_parquet_keeps_nan_metrics_and_vector_keys(tmp_path):
    import equinox as eqx
    import jax.numpy as jnp

    class VecConfig(eqx.Module):
        w: jnp.ndarray = eqx.field(converter=jnp.asarray, default=(1.0, 1.0))

    def ev(frame, cfg):
        s = jnp.sum(frame["img"][:, :2] * cfg.w)
        return {"s": s, "undefined": jnp.where(s > 1e9, s, jnp.nan)}

    out = tmp_path / "v.csv"
    sweep.run_sweep(sweep.Stage("vec", VecConfig(), evaluate=ev), T.tiny_frames(n=2), {"w": [(1.0, 2.0), (0.5, 0.0)]},
                    out=out, parquet=True, progress=False)
    t = pq.read_table(out.with_suffix(".parquet"))
    assert t.schema.field("w").type == pa.string() and t.column("w").to_pylist()[0] == "1.0 2.0"
    vals = t.column("value").to_pylist()
    assert sum(np.isnan(v) for v in vals) == 4 and t.schema.field("value").type == pa.float64()
