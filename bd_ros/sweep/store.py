"""Finished points on disk: part files as batches finish, merged into ``results.parquet``.

Layout of an output directory::

    DIR/parts/SWEEP.json          what the parts belong to (the spec's fingerprint, points)
    DIR/parts/part-*.parquet      rows of finished points, written as they come in
    DIR/results.parquet           every point, in point order (written at the end)

A part file is written under a temporary name and renamed into place, so a sweep killed at any
instant leaves only whole part files; the next run with the same spec reads them and computes
only the points they lack. A directory holding another sweep's parts is refused.
"""
from __future__ import annotations

import glob
import json
import os
import time
import uuid
from typing import Mapping

import numpy as np

from bd_ros.extras import require

pa = require('pyarrow', 'sweep', 'bd-sweep\'s result store')
pq = require('pyarrow.parquet', 'sweep', 'bd-sweep\'s result store')

__all__ = ['ResultStore', 'StoreError', 'table_from_columns']

#: Longest time finished rows wait in memory before they are written (s): at most this much
#: finished work is lost when the process is killed outright.
FLUSH_INTERVAL_S = 1.0


class StoreError(ValueError):
    """The output directory cannot hold this sweep (another sweep's results, unreadable)."""


def table_from_columns(columns: Mapping[str, np.ndarray]) -> pa.Table:
    """A pyarrow table of numpy columns (object columns as strings)."""
    arrays = {}
    for name, col in columns.items():
        col = np.asarray(col)
        arrays[name] = pa.array(col.tolist(), type=pa.string()) if col.dtype == object \
            else pa.array(col)
    return pa.table(arrays)


class ResultStore:
    """The finished points of one sweep in ``out_dir``.

    Parameters
    ----------
    out_dir : str
    fingerprint : str
        Identity of the sweep (:meth:`~bd_ros.sweep.spec.SweepSpec.fingerprint`).
    n_points : int
    """

    def __init__(self, out_dir: str, fingerprint: str, n_points: int):
        self.out_dir = out_dir
        self.parts_dir = os.path.join(out_dir, 'parts')
        self.n_points = n_points
        self._pending: list[pa.Table] = []
        self._last_flush = time.monotonic()
        os.makedirs(self.parts_dir, exist_ok=True)
        marker = os.path.join(self.parts_dir, 'SWEEP.json')
        identity = {'fingerprint': fingerprint, 'points': n_points}
        if os.path.exists(marker):
            try:
                with open(marker, encoding='utf-8') as f:
                    found = json.load(f)
            except (OSError, ValueError):
                raise StoreError(f'{marker}: unreadable; remove {self.parts_dir} to start '
                                 f'the sweep afresh') from None
            if found != identity:
                raise StoreError(f'{out_dir} holds results of a different sweep (the spec or '
                                 f'its base changed): choose another --out, or remove '
                                 f'{self.parts_dir} to start afresh')
        else:
            tmp = marker + '.tmp'
            with open(tmp, 'w', encoding='utf-8') as f:
                json.dump(identity, f)
            os.replace(tmp, marker)

    def _part_files(self) -> list[str]:
        return sorted(glob.glob(os.path.join(self.parts_dir, 'part-*.parquet')))

    def finished_table(self) -> pa.Table | None:
        """Every stored row (one per point; a point stored twice counts once)."""
        tables = [pq.read_table(p) for p in self._part_files()]
        if not tables:
            return None
        t = pa.concat_tables(tables, promote_options='default')
        points = t.column('point').to_numpy()
        _, first = np.unique(points, return_index=True)
        return t.take(pa.array(np.sort(first)))

    def finished_points(self) -> np.ndarray:
        """Indices of the points already stored."""
        t = self.finished_table()
        return np.zeros(0, np.int64) if t is None else np.sort(t.column('point').to_numpy())

    def add(self, columns: Mapping[str, np.ndarray]) -> None:
        """Rows of a finished batch; written now if the last write is old enough."""
        self._pending.append(table_from_columns(columns))
        if time.monotonic() - self._last_flush >= FLUSH_INTERVAL_S:
            self.flush()

    def flush(self) -> None:
        """Write the rows waiting in memory as one part file."""
        if self._pending:
            t = pa.concat_tables(self._pending, promote_options='default')
            first = int(t.column('point').to_numpy().min())
            name = os.path.join(self.parts_dir,
                                f'part-{first:09d}-{uuid.uuid4().hex[:8]}.parquet')
            pq.write_table(t, name + '.tmp')
            os.replace(name + '.tmp', name)
            self._pending = []
        self._last_flush = time.monotonic()

    def merge(self) -> pa.Table:
        """Write ``results.parquet``: every point, in point order. All points must be stored."""
        self.flush()
        t = self.finished_table()
        n = 0 if t is None else t.num_rows
        if n != self.n_points:
            raise StoreError(f'{self.out_dir}: {n} of {self.n_points} points stored')
        t = t.sort_by('point')
        path = os.path.join(self.out_dir, 'results.parquet')
        pq.write_table(t, path + '.tmp')
        os.replace(path + '.tmp', path)
        return t
