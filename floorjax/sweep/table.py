"""The sweep's tidy results table and its crash-safe journal.

Table layout: one row per (config, frame, metric), columns ``config`` (index of the config in the grid),
``frame`` (the frame's id), one column per grid key (the config's values), ``metric`` and ``value``. Rows are
sorted by (config index, frame position in the dataset, metric position in the stage's output); metric values
are written with ``'%.9g'`` (round-trips float32), config values by :func:`~floorjax.sweep.grid.format_value`. The
table holds results only (no timings or timestamps), so two runs of the same sweep give identical bytes.

Journal: while a sweep runs, each computed chunk's rows go to their own part file in ``.<table>.parts/``
(written to a temporary file, then renamed, never overwritten: names carry a run number and a sequence number).
The table itself is rewritten atomically (temporary file + ``os.replace``) from everything done so far every
``flush_seconds`` and at the end, when the parts are removed. A killed sweep leaves the last table and the parts;
``resume=True`` reads both, skips what is done and loses no row.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
import shutil
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from floorjax.io import atomic_write_bytes, atomic_write_text

FIXED_LEFT = ("config", "frame")
FIXED_RIGHT = ("metric", "value")


def format_metric(v) -> str:
    """Deterministic text of a metric value: integers as such, floats by ``'%.9g'``, ``nan``/``inf`` spelled out."""
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    f = float(v)
    if math.isnan(f):
        return "nan"
    if math.isinf(f):
        return "inf" if f > 0 else "-inf"
    return "%.9g" % f


def parse_cell(text: str):
    """CSV text -> int, float or str (the inverse of the formatting above, for reading tables back)."""
    if _INT.fullmatch(text):
        return int(text)
    try:
        return float(text)
    except ValueError:
        return text


_INT = re.compile(r"-?\d+")


def _csv_cell(text: str) -> str:
    """One CSV cell as the csv module writes it (quoted only when needed)."""
    if any(c in text for c in ',"\n\r'):
        return '"' + text.replace('"', '""') + '"'
    return text


class Table:
    """A small column table (no pandas needed).

    Attributes:
        columns: column names.
        rows: list of tuples of Python values (ints, floats, strings), one per row.
    """

    def __init__(self, columns: Sequence[str], rows: Iterable[Sequence]):
        self.columns = tuple(columns)
        self.rows = [tuple(r) for r in rows]

    def __len__(self) -> int:
        return len(self.rows)

    def __repr__(self) -> str:
        return f"Table({len(self.rows)} rows, columns={self.columns})"

    def column(self, name: str) -> list:
        if name not in self.columns:
            raise ValueError(f"column: expected one of {self.columns}, got {name!r}")
        i = self.columns.index(name)
        return [r[i] for r in self.rows]

    def where(self, **equal) -> "Table":
        """Rows whose columns equal the given values (``table.where(metric="f", space="hsv")``)."""
        idx = [(self.columns.index(k), v) for k, v in equal.items() if k in self.columns]
        missing = [k for k in equal if k not in self.columns]
        if missing:
            raise ValueError(f"where: unknown columns {missing}; columns are {self.columns}")
        return Table(self.columns, [r for r in self.rows if all(r[i] == v for i, v in idx)])

    def unique(self, name: str) -> list:
        seen = {}
        for v in self.column(name):
            seen.setdefault(v, None)
        return list(seen)

    @property
    def config_keys(self) -> tuple[str, ...]:
        return tuple(c for c in self.columns if c not in FIXED_LEFT + FIXED_RIGHT)

    def to_csv_text(self) -> str:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(self.columns)
        for r in self.rows:
            w.writerow([format_metric(v) if isinstance(v, float) and i == len(r) - 1 else
                        (v if isinstance(v, str) else _fmt_any(v)) for i, v in enumerate(r)])
        return buf.getvalue()

    def write_csv(self, path) -> None:
        atomic_write_text(path, self.to_csv_text())

    @classmethod
    def read_csv(cls, path) -> "Table":
        """Read a table written by a sweep (cells parsed back to int, float or str)."""
        with open(path, newline="") as f:
            return cls.from_csv_text(f.read())

    @classmethod
    def from_csv_text(cls, text: str) -> "Table":
        reader = csv.reader(io.StringIO(text))
        header = next(reader)
        text_cols = {i for i, c in enumerate(header) if c in ("frame", "metric")}
        return cls(header, [tuple(c if i in text_cols else parse_cell(c) for i, c in enumerate(row))
                            for row in reader])


def _fmt_any(v) -> str:
    from floorjax.sweep.grid import format_value

    return format_value(v)


def parquet_available() -> bool:
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        return False
    return True


def write_parquet(table: Table, path) -> None:
    """Write ``table`` as Parquet (atomically). Needs ``pyarrow`` (optional dependency)."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise ValueError("parquet output needs pyarrow (pip install pyarrow); CSV needs nothing") from None
    cols = {c: [r[i] for r in table.rows] for i, c in enumerate(table.columns)}
    tbl = pa.table({c: pa.array([str(v) if not isinstance(v, (int, float)) else v for v in vs])
                    for c, vs in cols.items()})
    buf = pa.BufferOutputStream()
    pq.write_table(tbl, buf)
    atomic_write_bytes(path, buf.getvalue().to_pybytes())


class Journal:
    """Rows done so far, backed by the table file and its part files (see the module docstring).

    Rows are keyed by integers ``(config index, frame position, metric position)`` of the current sweep; on disk a
    row is ``frame, <config values>, metric, value`` (parts) or ``config, frame, <config values>, metric, value``
    (the table), mapped back through the formatted config values, frame ids and metric names.

    Args:
        path: the table file (None: keep rows in memory only).
        config_keys: grid keys (the config columns).
        config_text: per config, its formatted values (one string per key).
        frame_ids: the dataset's frame ids, in order.
        metrics: the stage's metric names, in order.
        resume: read the table and parts first (else start afresh, removing old parts).
        meta: settings a resumed sweep must share (stored beside the parts, checked on resume).
    """

    def __init__(self, path, config_keys: Sequence[str], config_text: Sequence[tuple], frame_ids: Sequence[str],
                 metrics: Sequence[str], *, resume: bool, meta: dict | None = None):
        self.config_keys = tuple(config_keys)
        self.header = FIXED_LEFT + self.config_keys + FIXED_RIGHT
        self.done: dict[tuple[int, int, int], str] = {}
        self.run = 1
        self.seq = 0
        self.meta = dict(meta or {})
        self._cfg = [tuple(c) for c in config_text]
        self._cfg_cells = [",".join(_csv_cell(v) for v in c) for c in self._cfg]
        self._frames = list(frame_ids)
        self._frame_cells = [_csv_cell(f) for f in self._frames]
        self._metrics = list(metrics)
        self._metric_cells = [_csv_cell(m) for m in self._metrics]
        self._cfg_index = {c: i for i, c in enumerate(self._cfg)}
        self._frame_index = {f: i for i, f in enumerate(self._frames)}
        self._metric_index = {m: i for i, m in enumerate(self._metrics)}
        self.path = None if path is None else Path(path)
        if self.path is None:  # in memory only
            return
        self.parts = self.path.parent / f".{self.path.name}.parts"
        if not resume:
            if self.parts.exists():
                shutil.rmtree(self.parts)
            return
        if self.path.exists():
            self._read(self.path, has_config=True)
        meta_path = self.parts / "meta.json"
        if meta_path.exists():
            old = json.loads(meta_path.read_text())
            if old != self.meta:
                raise ValueError(f"resume: the killed sweep ran with {old}, this one with {self.meta}; "
                                 "resume with the same settings (the table's float roundings depend on them)")
        if self.parts.is_dir():
            runs = []
            for p in sorted(self.parts.glob("part-*.csv")):
                m = re.fullmatch(r"part-(\d+)-(\d+)\.csv", p.name)
                if m:
                    runs.append(int(m.group(1)))
                    self._read(p, has_config=False)
            self.run = max(runs, default=0) + 1

    def _read(self, path: Path, *, has_config: bool) -> None:
        want = self.header if has_config else self.header[1:]
        with open(path, newline="") as f:
            reader = csv.reader(f)
            try:
                header = tuple(next(reader))
            except StopIteration:
                return
            if header != want:
                raise ValueError(f"resume: {path} has columns {header}, but this sweep writes {want}; "
                                 "use another output path or the same grid keys")
            off = 1 if has_config else 0
            for row in reader:
                if len(row) != len(want):
                    continue  # cannot happen with atomic writes; tolerate a foreign partial line
                frame, cfg, metric = row[off], tuple(row[off + 1:-2]), row[-2]
                ci = self._cfg_index.get(cfg)
                fi = self._frame_index.get(frame)
                mi = self._metric_index.get(metric)
                if ci is None or fi is None or mi is None:
                    raise ValueError(f"resume: row {row} of {path} is not part of this sweep "
                                     "(different grid, frames or stage); use another output path")
                self.done[(ci, fi, mi)] = row[-1]

    def add(self, rows: list[tuple[int, int, int, str]]) -> None:
        """Record rows ``[(config, frame position, metric position, formatted value)]`` durably (one new part
        file, atomic)."""
        for ci, fi, mi, val in rows:
            self.done[(ci, fi, mi)] = val
        if self.path is None or not rows:
            return
        self.seq += 1
        if not (self.parts / "meta.json").exists():
            atomic_write_text(self.parts / "meta.json", json.dumps(self.meta, sort_keys=True))
        fc, cc, mc = self._frame_cells, self._cfg_cells, self._metric_cells
        lines = [",".join(_csv_cell(h) for h in self.header[1:])]
        sep = "," if self.config_keys else ""
        lines += [f"{fc[fi]},{cc[ci]}{sep}{mc[mi]},{val}" if self.config_keys else f"{fc[fi]},{mc[mi]},{val}"
                  for ci, fi, mi, val in rows]
        atomic_write_text(self.parts / f"part-{self.run:04d}-{self.seq:06d}.csv", "\n".join(lines) + "\n")

    def render(self) -> str:
        """The sorted table text of every row done."""
        fc, cc, mc = self._frame_cells, self._cfg_cells, self._metric_cells
        lines = [",".join(_csv_cell(h) for h in self.header)]
        if self.config_keys:
            lines += [f"{k[0]},{fc[k[1]]},{cc[k[0]]},{mc[k[2]]},{self.done[k]}" for k in sorted(self.done)]
        else:
            lines += [f"{k[0]},{fc[k[1]]},{mc[k[2]]},{self.done[k]}" for k in sorted(self.done)]
        return "\n".join(lines) + "\n"

    def table(self) -> "Table":
        """Every row done as a :class:`Table`, equal to ``Table.read_csv`` of the rendered text."""
        cfg_vals = [tuple(parse_cell(v) for v in c) for c in self._cfg]
        rows = []
        for k in sorted(self.done):
            ci, fi, mi = k
            rows.append((ci, self._frames[fi]) + cfg_vals[ci] + (self._metrics[mi], parse_cell(self.done[k])))
        return Table(self.header, rows)

    def flush(self, text: str | None = None) -> None:
        if self.path is not None:
            atomic_write_text(self.path, self.render() if text is None else text)

    def close(self) -> None:
        """After the final flush: the table holds everything, the parts are no longer needed."""
        if self.path is not None and self.parts.exists():
            shutil.rmtree(self.parts)
        self.seq = 0


def ensure_dir(path) -> None:
    os.makedirs(Path(path).parent, exist_ok=True)
