"""The sweep's tidy results table and its crash-safe journal.

Table layout: one row per (config, frame, metric), columns ``config`` (index of the config in the grid),
``frame`` (the frame's id), one column per grid key (the config's values), ``metric`` and ``value``. Rows are
sorted by (config index, frame position in the dataset, metric position in the stage's output); metric values
are written with ``'%.9g'`` (round-trips float32), config values by :func:`~floorjax.sweep.grid.format_value`. The
table holds results only (no timings or timestamps), so two runs of the same sweep give identical bytes.

Journal: while a sweep runs, each computed chunk's values go to their own part file in ``.<table>.parts/``
(``part-<run>-<seq>.npz``, written to a temporary file, then renamed, never overwritten: names carry a run number
and a sequence number).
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


def arrow_schema(table: Table):
    """The table's column types (``pyarrow.Schema``), the same for its CSV and its Parquet file: ``config``
    int64, ``frame`` and ``metric`` string, ``value`` float64 (NaN where the metric is undefined), and each config
    column int64 when every value is an integer, float64 when every value is a number, else string (static
    choices, ``AxB`` tuples, vectors written ``a b c``, ``true``/``false``)."""
    import pyarrow as pa

    types = []
    for i, c in enumerate(table.columns):
        vals = [r[i] for r in table.rows]
        if c == "config":
            t = pa.int64()
        elif c in ("frame", "metric"):
            t = pa.string()
        elif c == "value":
            t = pa.float64()
        elif vals and all(isinstance(v, int) and not isinstance(v, bool) for v in vals):
            t = pa.int64()
        elif vals and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            t = pa.float64()
        else:
            t = pa.string()
        types.append(pa.field(c, t))
    return pa.schema(types)


def to_arrow(table: Table):
    """The table as a ``pyarrow.Table`` with :func:`arrow_schema`."""
    import pyarrow as pa

    schema = arrow_schema(table)
    cols = []
    for i, f in enumerate(schema):
        vals = [r[i] for r in table.rows]
        if pa.types.is_string(f.type):
            vals = [v if isinstance(v, str) else _fmt_any(v) for v in vals]
        elif pa.types.is_floating(f.type):
            vals = [float(v) for v in vals]
        cols.append(pa.array(vals, type=f.type))
    return pa.Table.from_arrays(cols, schema=schema)


def write_parquet(table: Table, path) -> None:
    """Write ``table`` as Parquet (atomically), typed by :func:`arrow_schema`. Needs ``pyarrow`` (the
    ``parquet`` extra)."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise ValueError("parquet output needs pyarrow (pip install 'floorjax[parquet]'); CSV needs nothing") from None
    buf = pa.BufferOutputStream()
    pq.write_table(to_arrow(table), buf)
    atomic_write_bytes(path, buf.getvalue().to_pybytes())


def read_table(path, *, as_pandas: bool | None = None):
    """A sweep table (``.csv`` or ``.parquet``) as a pandas DataFrame (when pandas is installed, or
    ``as_pandas=True``) else a ``pyarrow.Table``, with the same column types from either file
    (:func:`arrow_schema`)."""
    import pyarrow.parquet as pq

    path = Path(path)
    tbl = pq.read_table(path) if path.suffix == ".parquet" else to_arrow(Table.read_csv(path))
    if as_pandas is None:
        try:
            import pandas  # noqa: F401
        except ImportError:
            as_pandas = False
        else:
            as_pandas = True
    return tbl.to_pandas() if as_pandas else tbl


class Journal:
    """Rows done so far, backed by the table file, its part files and its fingerprint (see the module docstring).

    Rows are keyed by integers ``(config index, frame position, metric position)`` of the current sweep and held
    densely: ``values (configs, frames, metrics)`` float64 (a float32 metric exactly, an int metric as an exact
    integer) and ``have`` (same shape, bool: the row is done). On disk a row is ``config, frame, <config
    values>, metric, value`` (the table, rendered in bulk: one ``%``-format of a per-config template); a part file
    ``part-<run>-<seq>.npz`` holds one chunk's values and mask with the config texts, frame ids and metric names
    they belong to (checked on resume). Part files ``part-*.csv`` of an older run (``frame, <config values>,
    metric, value``) are still read.

    Texts are ``'%.9g'`` of the value (floats) or ``'%d'`` (int and bool metrics; ``int_metrics``), exactly
    :func:`format_metric`'s; a resumed row's text is parsed back to the float64 it came from, so a resumed table
    renders byte-identical to an uninterrupted one.

    The sweep's fingerprint (:mod:`floorjax.sweep.fingerprint`) lives beside the table in ``.<table>.sweep.json``;
    frame content hashes recorded while running go to ``hashes-*.json`` in the parts folder (each written before
    the part that needs it) and into the fingerprint file at every flush. A fresh run (``resume=False``) replaces
    the table by its header and writes the new fingerprint first, so the table only ever holds rows of the sweep
    its fingerprint describes.

    Args:
        path: the table file (None: keep rows in memory only).
        config_keys: grid keys (the config columns).
        config_text: per config, its formatted values (one string per key).
        frame_ids: the dataset's frame ids, in order.
        metrics: the stage's metric names, in order.
        resume: read the table and parts first (else start afresh, removing old parts).
        fingerprint: the sweep's fingerprint; on resume, any difference from the stored one (or no stored one
            beside an existing table) raises ``ValueError`` naming what changed, before anything is written.
        int_metrics: names of the metrics with integer (or bool) values, written with ``'%d'``.
    """

    def __init__(self, path, config_keys: Sequence[str], config_text: Sequence[tuple], frame_ids: Sequence[str],
                 metrics: Sequence[str], *, resume: bool, fingerprint: dict | None = None,
                 int_metrics: Sequence[str] = ()):
        self.config_keys = tuple(config_keys)
        self.header = FIXED_LEFT + self.config_keys + FIXED_RIGHT
        self.run = 1
        self.seq = 0
        self.fingerprint = json.loads(json.dumps(fingerprint or {}))
        self.fingerprint.setdefault("frames", {}).setdefault("hashes", {})
        self.stored_hashes: dict[str, str] = {}
        self._cfg = [tuple(c) for c in config_text]
        self._cfg_cells = [",".join(_csv_cell(v) for v in c) for c in self._cfg]
        self._frames = list(frame_ids)
        self._frame_cells = [_csv_cell(f) for f in self._frames]
        self._metrics = list(metrics)
        self._metric_cells = [_csv_cell(m) for m in self._metrics]
        self._spec = ["%d" if m in set(int_metrics) else "%.9g" for m in self._metrics]
        self._cfg_index = {c: i for i, c in enumerate(self._cfg)}
        self._frame_index = {f: i for i, f in enumerate(self._frames)}
        self._metric_index = {m: i for i, m in enumerate(self._metrics)}
        shape = (len(self._cfg), len(self._frames), len(self._metrics))
        self.values = np.zeros(shape, np.float64)
        self.have = np.zeros(shape, bool)
        self._template_cache = None
        self.path = None if path is None else Path(path)
        if self.path is None:  # in memory only
            return
        self.parts = self.path.parent / f".{self.path.name}.parts"
        self.fp_path = fingerprint_path(self.path)
        if resume and (self.path.exists() or self.parts.exists()):
            self._resume()
            return
        if self.parts.exists():
            shutil.rmtree(self.parts)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.path, ",".join(_csv_cell(h) for h in self.header) + "\n")
        self._write_fingerprint()

    @property
    def done(self) -> dict[tuple[int, int, int], str]:
        """``{(config, frame position, metric position): text}`` of every row done (built on access)."""
        return {(int(c), int(f), int(m)): self._text(c, f, m) for c, f, m in np.argwhere(self.have)}

    def _text(self, ci, fi, mi) -> str:
        return self._spec[mi] % self.values[ci, fi, mi]

    def _resume(self) -> None:
        from floorjax.sweep.fingerprint import differences

        if not self.fp_path.exists():
            raise ValueError(f"resume: {self.path} has no fingerprint ({self.fp_path.name}): it was not written by "
                             "this version's sweep engine, so nothing proves it is this sweep; refusing to append "
                             "to it (write to another output path, or run without --resume to replace it)")
        old = json.loads(self.fp_path.read_text())
        hashes = dict((old.get("frames") or {}).get("hashes") or {})
        if self.parts.is_dir():
            for p in sorted(self.parts.glob("hashes-*.json")):
                hashes.update(json.loads(p.read_text()))
        old.setdefault("frames", {})["hashes"] = hashes
        diffs = differences(old, self.fingerprint, check_hashes=False)
        if diffs:
            raise ValueError(f"resume: {self.path} holds another sweep, refusing to mix them (nothing was written); "
                             f"what changed: {'; '.join(diffs)}. Resume with the same stage, grid, base config, "
                             "settings, key and frames, or write to another output path")
        self.stored_hashes = hashes
        self.fingerprint["frames"]["hashes"] = dict(hashes)
        if self.path.exists():
            self._read(self.path, has_config=True)
        if self.parts.is_dir():
            runs = []
            for p in sorted(self.parts.glob("part-*")):
                m = re.fullmatch(r"part-(\d+)-(\d+)\.(csv|npz)", p.name)
                if m:
                    runs.append(int(m.group(1)))
                    if m.group(3) == "csv":
                        self._read(p, has_config=False)
                    else:
                        self._read_npz(p)
            self.run = max(runs, default=0) + 1

    def check_frames(self, hashes: dict) -> None:
        """Raise ``ValueError`` if a frame's content hash differs from the one recorded by the resumed sweep."""
        from floorjax.sweep.fingerprint import differences

        diffs = differences({"frames": {"hashes": self.stored_hashes}}, {"frames": {"hashes": hashes}})
        if diffs:
            raise ValueError(f"resume: {self.path} holds another sweep, refusing to mix them (nothing was written); "
                             f"what changed: {'; '.join(diffs)}. Resume with the same frames, or write to another "
                             "output path")

    def _write_fingerprint(self) -> None:
        if self.path is not None:
            atomic_write_text(self.fp_path, json.dumps(self.fingerprint, sort_keys=True, indent=1) + "\n")

    def _foreign(self, what, path) -> ValueError:
        return ValueError(f"resume: {what} of {path} is not part of this sweep (different grid, frames or stage); "
                          "use another output path")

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
                    raise self._foreign(f"row {row}", path)
                try:
                    v = float(row[-1])  # '%.9g' / '%d' texts parse back exactly to the value they came from
                except ValueError:
                    raise self._foreign(f"value {row[-1]!r} of row {row}", path) from None
                self.values[ci, fi, mi] = v
                self.have[ci, fi, mi] = True

    def _read_npz(self, path: Path) -> None:
        with np.load(path, allow_pickle=False) as z:
            cfgs = [tuple(json.loads(str(c))) for c in z["configs"]]
            frames = [str(f) for f in z["frames"]]
            metrics = [str(m) for m in z["metrics"]]
            vals, mask = z["values"], z["mask"]
        ci = [self._cfg_index.get(c) for c in cfgs]
        fi = [self._frame_index.get(f) for f in frames]
        mi = [self._metric_index.get(m) for m in metrics]
        for name, idx, src in (("config", ci, cfgs), ("frame", fi, frames), ("metric", mi, metrics)):
            if any(i is None for i in idx):
                raise self._foreign(f"{name} {src[idx.index(None)]!r}", path)
        sel = np.ix_(ci, fi, mi)
        self.values[sel] = np.where(mask, vals, self.values[sel])
        self.have[sel] |= mask

    def add_block(self, configs: Sequence[int], frames: Sequence[int], values: np.ndarray,
                  hashes: dict | None = None, *, only_new: bool = False) -> None:
        """Record one chunk durably (one new part file, atomic): ``values (len(configs), len(frames), metrics)``
        of configs ``configs`` (indices) on frames ``frames`` (positions); ``hashes`` ``{frame id: content
        sha256}`` of frames not recorded yet (a ``hashes-*.json`` file written before the part). ``only_new``:
        keep rows already done as they are (a resumed sweep recomputing a partly done chunk)."""
        values = np.asarray(values, np.float64)
        sel = np.ix_(np.asarray(configs, np.intp), np.asarray(frames, np.intp))
        mask = ~self.have[sel] if only_new else np.ones(values.shape, bool)
        if only_new:
            self.values[sel] = np.where(mask, values, self.values[sel])
        else:
            self.values[sel] = values
        self.have[sel] |= mask
        known = self.fingerprint["frames"]["hashes"]
        new = {k: v for k, v in (hashes or {}).items() if known.get(k) != v}
        known.update(new)
        if self.path is None or not (mask.any() or new):
            return
        self.seq += 1
        if new:
            atomic_write_text(self.parts / f"hashes-{self.run:04d}-{self.seq:06d}.json", json.dumps(new))
        if not mask.any():
            return
        buf = io.BytesIO()
        np.savez(buf, configs=np.asarray([json.dumps(list(self._cfg[c])) for c in configs]),
                 frames=np.asarray([self._frames[f] for f in frames]), metrics=np.asarray(self._metrics),
                 values=values, mask=mask)
        atomic_write_bytes(self.parts / f"part-{self.run:04d}-{self.seq:06d}.npz", buf.getvalue())

    def _template(self):
        """The text of one config's rows on every frame and metric, with ``\\x00`` for the config index and
        ``\\x01`` for its cells and ``%`` placeholders for the values (None if a cell holds those characters)."""
        if self._template_cache is None:
            cells = self._frame_cells + self._metric_cells + self._cfg_cells
            if any("\x00" in c or "\x01" in c for c in cells):
                self._template_cache = False
            else:
                fc = [c.replace("%", "%%") for c in self._frame_cells]
                mc = [f"{c.replace('%', '%%')},{s}\n" for c, s in zip(self._metric_cells, self._spec)]
                mid = ",\x01," if self.config_keys else ","
                self._template_cache = "".join(f"\x00,{f}{mid}{m}" for f in fc for m in mc)
        return self._template_cache or None

    def render(self) -> str:
        """The sorted table text of every row done."""
        fc, cc, mc = self._frame_cells, self._cfg_cells, self._metric_cells
        out = [",".join(_csv_cell(h) for h in self.header) + "\n"]
        n_rows = self.have.shape[1] * self.have.shape[2]
        per_cfg = self.have.reshape(self.have.shape[0], -1).sum(axis=1)
        template = self._template() if n_rows else None
        for ci in np.flatnonzero(per_cfg):
            ci = int(ci)
            if per_cfg[ci] == n_rows and template is not None:
                t = template.replace("\x00", str(ci))
                if self.config_keys:
                    t = t.replace("\x01", cc[ci].replace("%", "%%"))
                out.append(t % tuple(self.values[ci].ravel().tolist()))
                continue
            for fi, mi in np.argwhere(self.have[ci]):
                val = self._text(ci, fi, mi)
                out.append(f"{ci},{fc[fi]},{cc[ci]},{mc[mi]},{val}\n" if self.config_keys
                           else f"{ci},{fc[fi]},{mc[mi]},{val}\n")
        return "".join(out)

    def table(self) -> "Table":
        """Every row done as a :class:`Table`, equal to ``Table.read_csv`` of the rendered text."""
        cfg_vals = [tuple(parse_cell(v) for v in c) for c in self._cfg]
        rows = []
        for ci, fi, mi in np.argwhere(self.have):
            rows.append((int(ci), self._frames[fi]) + cfg_vals[ci] + (self._metrics[mi],
                                                                      parse_cell(self._text(ci, fi, mi))))
        return Table(self.header, rows)

    def flush(self, text: str | None = None) -> None:
        if self.path is not None:
            self._write_fingerprint()  # first: its frame hashes cover every row the table gets
            atomic_write_text(self.path, self.render() if text is None else text)

    def close(self) -> None:
        """After the final flush: the table holds everything, the parts are no longer needed."""
        if self.path is not None and self.parts.exists():
            shutil.rmtree(self.parts)
        self.seq = 0


def fingerprint_path(path) -> Path:
    """Where the fingerprint of the sweep whose table is ``path`` lives: ``.<name>.sweep.json`` beside it."""
    path = Path(path)
    return path.parent / f".{path.name}.sweep.json"


def ensure_dir(path) -> None:
    os.makedirs(Path(path).parent, exist_ok=True)
