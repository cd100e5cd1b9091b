"""The rows of a scan on disk: one Parquet file per finished batch, then one file.

``DIR/parts/part-<batch>.parquet`` is written atomically when a batch finishes, with the
run's key, the batch index and its first sample in the file's metadata; ``DIR/parts/run.json``
holds the run's fingerprint (what decides the rows).  After an interruption every part
present is a whole batch, so a resumed run solves only the missing batches: nothing is lost,
nothing is solved or written twice.  :meth:`ScanStore.combine` streams the parts, in sample
order, into ``DIR/scan.parquet`` (one row group per part, so memory stays one batch).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from hexopt.results.io import (PointStoreMismatch, atomic_open, fingerprint_differences,
                               fingerprint_key, read_json, write_json_atomic)

__all__ = ["ScanStore", "rows_table", "COLUMN_UNITS", "SCAN_FILE", "PARTS"]

#: Version of the row layout: part files of another layout are never resumed into a file.
ROWS_VERSION = 2
SCAN_FILE = "scan.parquet"
PARTS = "parts"
_META = b"hexopt_scan"

#: Units of the fixed columns (the varied parameters take their layout units).
COLUMN_UNITS = {"sample": "-", "success": "-", "reason": "-", "message": "-",
                "spectral_radius": "-", "margin": "-", "mean_speed": "m/s",
                "stride_period": "s", "v": "m/s", "delta": "rad", "omega": "rad/s",
                "stable": "-", "seed": "-", "homotopy_steps": "-", "time_s": "s",
                **{f"lambda{k}_{part}": "-" for k in (1, 2, 3) for part in ("re", "im")}}


def rows_table(results, names, units: dict) -> pa.Table:
    """A pyarrow table of :class:`~hexopt.analysis.scan.SampleResult` rows.

    Columns: ``sample``, one per varied parameter (``names``), then ``success``,
    ``reason`` (a :class:`~hexopt.results.records.SampleReason` value), ``message``,
    ``spectral_radius``, ``margin``, ``mean_speed``, ``stride_period``, the fixed point
    ``v``, ``delta``, ``omega``, the nontrivial eigenvalues by decreasing modulus
    ``lambda1_re``, ``lambda1_im``, ... ``lambda3_im``, ``stable``, ``seed``,
    ``homotopy_steps``, ``time_s``.
    The schema metadata ``units`` maps every column to its SI unit.
    """
    values = np.array([r.values for r in results], float).reshape(len(results), len(names))
    cols = {"sample": pa.array([r.sample for r in results], pa.int64())}
    for j, name in enumerate(names):
        cols[name] = pa.array(values[:, j], pa.float64())
    f64 = lambda xs: pa.array(np.asarray(list(xs), float), pa.float64())  # noqa: E731
    cols.update({
        "success": pa.array([r.success for r in results], pa.bool_()),
        "reason": pa.array([r.reason.value for r in results], pa.string()),
        "message": pa.array([r.message for r in results], pa.string()),
        "spectral_radius": f64(r.spectral_radius for r in results),
        "margin": f64(r.margin for r in results),
        "mean_speed": f64(r.mean_speed for r in results),
        "stride_period": f64(r.stride_period for r in results),
        "v": f64(r.fixed_point[0] for r in results),
        "delta": f64(r.fixed_point[1] for r in results),
        "omega": f64(r.fixed_point[2] for r in results),
        **{f"lambda{k + 1}_{short}": f64(getattr(r.eigenvalues[k], part) for r in results)
           for k in range(3) for short, part in (("re", "real"), ("im", "imag"))},
        "stable": pa.array([r.stable for r in results], pa.bool_()),
        "seed": pa.array([r.seed for r in results], pa.int64()),
        "homotopy_steps": pa.array([r.homotopy_steps for r in results], pa.int32()),
        "time_s": f64(r.time_s for r in results),
    })
    all_units = {**{n: units[n] for n in names}, **COLUMN_UNITS}
    table = pa.table(cols)
    return table.replace_schema_metadata({b"units": json.dumps(all_units).encode()})


class ScanStore:
    """The finished batches of one scan run under ``DIR/parts/``.

    Parameters
    ----------
    directory : str or Path
        Output directory of the scan.
    fingerprint : dict
        What decides the rows (:meth:`~hexopt.app.scan_problem.ScanProblem.fingerprint`).
    """

    STAMP = "run.json"

    def __init__(self, directory, fingerprint: dict):
        self.directory = Path(directory)
        self.root = self.directory / PARTS
        self.fingerprint = {**fingerprint, "rows_version": ROWS_VERSION}
        self.run_key = fingerprint_key(self.fingerprint)
        self.rejected: dict[str, str] = {}

    def open(self, resume: bool) -> "ScanStore":
        """Check the stamp (``resume``: refuse another run's parts), then write this run's.
        Without ``resume`` the parts of an earlier run are removed.

        Raises
        ------
        PointStoreMismatch
            With ``resume``, when the parts were written for another scan file or version.
        """
        stamp = self.root / self.STAMP
        if resume and stamp.is_file():
            try:
                old = read_json(stamp)
            except (OSError, ValueError) as exc:
                old = {"fingerprint": {}, "key": f"unreadable ({exc})"}
            if old.get("key") != self.run_key:
                diff = fingerprint_differences(old.get("fingerprint") or {}, self.fingerprint)
                raise PointStoreMismatch(
                    f"--resume: the rows in {self.root} were computed for another scan; what "
                    f"differs: {'; '.join(diff) or old.get('key')}. Rerun without --resume "
                    f"(old results move aside), or with the same scan file")
        self.root.mkdir(parents=True, exist_ok=True)
        if not resume:
            for part in self.root.glob("part-*.parquet"):
                part.unlink()
        write_json_atomic(stamp, {"key": self.run_key, "fingerprint": self.fingerprint})
        return self

    def _path(self, batch: int) -> Path:
        return self.root / f"part-{batch:07d}.parquet"

    def save(self, batch: int, start: int, table: pa.Table) -> Path:
        """Write the rows of ``batch`` (first sample ``start``) atomically."""
        meta = dict(table.schema.metadata or {})
        meta[_META] = json.dumps({"run": self.run_key, "batch": batch, "start": start,
                                  "rows": table.num_rows}).encode()
        path = self._path(batch)
        with atomic_open(path, "wb") as fh:
            pq.write_table(table.replace_schema_metadata(meta), fh)
        return path

    def done(self, expected: dict) -> set[int]:
        """Batches already on disk, intact and of this run; ``expected`` maps a batch index
        to ``(start, rows)``.  Other part files go to :attr:`rejected` (and are redone)."""
        if not self.root.is_dir():
            return set()
        out = set()
        for path in sorted(self.root.glob("part-*.parquet")):
            try:
                meta = json.loads(pq.read_schema(path).metadata[_META])
                batch = int(meta["batch"])
            except Exception as exc:  # unreadable, truncated, foreign
                self.rejected[path.name] = f"unreadable ({type(exc).__name__})"
                continue
            if meta.get("run") != self.run_key:
                self.rejected[path.name] = "written for another run"
            elif path != self._path(batch) or expected.get(batch) != (meta["start"], meta["rows"]):
                self.rejected[path.name] = "not a batch of this scan"
            elif pq.read_metadata(path).num_rows != meta["rows"]:
                self.rejected[path.name] = "row count differs from its metadata"
            else:
                out.add(batch)
        return out

    def combine(self, batches) -> Path:
        """Stream the parts of ``batches`` (in this order) into ``DIR/scan.parquet``."""
        target = self.directory / SCAN_FILE
        with atomic_open(target, "wb") as fh:
            writer = None
            try:
                for b in batches:
                    table = pq.read_table(self._path(b))
                    meta = dict(table.schema.metadata or {})
                    meta.pop(_META, None)
                    meta[_META] = json.dumps({"run": self.run_key}).encode()
                    table = table.replace_schema_metadata(meta)
                    if writer is None:
                        writer = pq.ParquetWriter(fh, table.schema)
                    writer.write_table(table)
            finally:
                if writer is not None:
                    writer.close()
        return target
