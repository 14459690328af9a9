"""The results of a campaign on disk: a Parquet dataset written incrementally and crash-safe.

``DIR/results.parquet/`` is a folder of Parquet part files (pyarrow), each holding the rows
of one batch of finished runs (:meth:`ResultStore.write`):

* a part is written to a hidden temporary file in the same folder, flushed to disk and then
  renamed to ``part-<time ns>-<pid>-<n>.parquet`` (an atomic rename on POSIX file systems),
  so a part is either complete or absent; a crash in between leaves only the temporary file,
  which readers ignore (and :meth:`ResultStore.clean` removes);
* a run is recorded once its row is in a part; a campaign started again with the same
  folder skips the recorded run ids (:meth:`ResultStore.recorded_ids`) and runs the rest;
* :meth:`ResultStore.read` concatenates the parts (their schemas unified, so parts of specs
  with other gain axes read together, missing columns null) and keeps the first row of each
  run id (a run written twice, e.g. by two drivers on one folder, counts once).

The dataset reads with any Parquet reader, e.g. ``pyarrow.dataset.dataset(path)``. The
columns are those of :mod:`qprate.campaigns.columns` (``docs/campaigns.md``, "Results").
"""

from __future__ import annotations

import itertools
import os
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ..errors import OutputPathError
from .columns import PARAM_COLUMNS, RESULT_COLUMNS, VERSION_COLUMNS, duration_column

#: The dataset folder's name inside a campaign's output folder.
RESULTS_NAME = "results.parquet"
_PART_GLOB = "part-*.parquet"
_counter = itertools.count()


def schema_columns(gain_names: Sequence[str], phase_names: Sequence[str]) -> dict[str, str]:
    """Column name -> pyarrow type name of a campaign: parameters, gains, results, durations, versions."""
    cols = dict(PARAM_COLUMNS)
    cols.update({g: "float64" for g in gain_names})
    cols.update(RESULT_COLUMNS)
    cols.update({duration_column(p): "float64" for p in phase_names})
    cols.update(VERSION_COLUMNS)
    return cols


def arrow_schema(columns: Mapping[str, str]) -> Any:
    """The ``pyarrow.Schema`` of ``columns`` (name -> type name)."""
    import pyarrow as pa

    types = {"string": pa.string(), "int64": pa.int64(), "float64": pa.float64(), "bool": pa.bool_()}
    return pa.schema([pa.field(name, types[kind]) for name, kind in columns.items()])


def _cell(value: Any, kind: str) -> Any:
    """A row's value as the column's type (None for missing and for non-finite floats)."""
    if value is None:
        return None
    if kind == "float64":
        x = float(value)
        return x if x == x and abs(x) != float("inf") else None
    if kind == "int64":
        return int(value)
    if kind == "bool":
        return bool(value)
    return str(value)


class ResultStore:
    """The Parquet dataset ``folder`` (module doc).

    Args:
        folder: the dataset folder (``DIR/results.parquet``); created by the first write.
        columns: column name -> type name (:func:`schema_columns`); rows are written with
            exactly these columns (missing values null, other keys dropped).
    """

    def __init__(self, folder: str | Path, columns: Mapping[str, str] | None = None) -> None:
        self.folder = Path(folder)
        self.columns = dict(columns) if columns is not None else {}

    def parts(self) -> list[Path]:
        """The complete part files, in name (i.e. write) order."""
        if not self.folder.is_dir():
            return []
        return sorted(p for p in self.folder.glob(_PART_GLOB) if p.is_file())

    def clean(self) -> int:
        """Remove temporary files a crash left behind; returns how many."""
        if not self.folder.is_dir():
            return 0
        stale = [p for p in self.folder.glob(".part-*.tmp") if p.is_file()]
        for p in stale:
            p.unlink()
        return len(stale)

    def write(self, rows: Iterable[Mapping[str, Any]]) -> Path | None:
        """Write ``rows`` as one new part (atomically, module doc); returns its path (None for no rows).

        Raises:
            OutputPathError: the folder cannot be created or written.
        """
        import pyarrow as pa
        import pyarrow.parquet as pq

        rows = list(rows)
        if not rows:
            return None
        if not self.columns:
            raise OutputPathError("the result store has no columns to write", str(self.folder))
        table = pa.Table.from_pylist([{c: _cell(r.get(c), k) for c, k in self.columns.items()} for r in rows],
                                     schema=arrow_schema(self.columns))
        name = f"part-{time.time_ns():020d}-{os.getpid()}-{next(_counter):06d}.parquet"
        tmp = self.folder / f".{name}.tmp"
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            with open(tmp, "wb") as f:
                pq.write_table(table, f)
                f.flush()
                os.fsync(f.fileno())
            final = self.folder / name
            os.replace(tmp, final)
            _fsync_dir(self.folder)
        except OSError as exc:
            raise OutputPathError(f"cannot write results into {str(self.folder)!r}: {exc.strerror or exc}",
                                  str(self.folder)) from exc
        return final

    def read(self, columns: Sequence[str] | None = None) -> Any:
        """Every recorded row as one ``pyarrow.Table`` (first row per run id; empty table if none)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        tables = [pq.read_table(p, columns=list(columns) if columns is not None else None) for p in self.parts()]
        if not tables:
            schema = arrow_schema(self.columns or {"run_id": "string"})
            return schema.empty_table() if columns is None else schema.empty_table().select(
                [c for c in columns if c in schema.names])
        table = pa.concat_tables(tables, promote_options="permissive")
        ids = table.column("run_id").to_pylist()
        seen: set[str] = set()
        keep = [i for i, r in enumerate(ids) if not (r in seen or seen.add(r))]  # type: ignore[func-returns-value]
        return table if len(keep) == len(ids) else table.take(keep)

    def recorded_ids(self) -> set[str]:
        """The run ids of every recorded row."""
        if not self.parts():
            return set()
        return set(self.read(["run_id"]).column("run_id").to_pylist())

    def row_count(self) -> int:
        """Rows in the parts, duplicates included."""
        import pyarrow.parquet as pq

        return sum(pq.ParquetFile(p).metadata.num_rows for p in self.parts())


def _fsync_dir(folder: Path) -> None:
    """Flush a folder's entries (the rename) to disk where the platform allows it."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


__all__ = ["RESULTS_NAME", "ResultStore", "arrow_schema", "schema_columns"]
