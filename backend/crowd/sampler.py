"""A bounded, evenly spaced subset of a stream of unknown length.

The crowd trainer reads a scope's whole log once per rebuild, however large the scope has
grown, and must keep its memory bounded: per demonstrator it keeps an :class:`EvenSample`
of their demonstrated pairs. The sample holds every ``stride``-th row of the stream (rows
``0, s, 2s, …``); when it would exceed its capacity it drops every other row and doubles
the stride. So at any time it holds between ``capacity / 2`` and ``capacity`` rows (once
the stream is that long), evenly spread over *all* of the stream — early and late play
alike — and it never holds more than ``capacity + batch`` rows while adding a batch.

Pure numpy: no database, no asyncio.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np


class EvenSample:
    """At most ``capacity`` rows of a stream, evenly spaced over it (module docstring).

    Parameters
    ----------
    capacity
        Most rows kept (>= 2).
    columns
        Name -> (row shape, dtype) of every column a row has.

    Examples
    --------
    >>> s = EvenSample(4, {"x": ((), np.int64)})
    >>> s.add_many(x=np.arange(10))
    >>> s.arrays()["x"].tolist(), s.stride, s.seen
    ([0, 4, 8], 4, 10)
    """

    def __init__(self, capacity: int, columns: Mapping[str, tuple[tuple[int, ...], type]]) -> None:
        if capacity < 2:
            raise ValueError("capacity must be >= 2")
        if not columns:
            raise ValueError("need at least one column")
        self.capacity = int(capacity)
        self.stride = 1
        self.seen = 0
        self._shapes = {k: tuple(shape) for k, (shape, _) in columns.items()}
        self._cols = {
            k: np.empty((0, *shape), dtype=dtype) for k, (shape, dtype) in columns.items()
        }

    def __len__(self) -> int:
        return len(next(iter(self._cols.values())))

    def add_many(self, **arrays: np.ndarray) -> None:
        """Append a batch of rows (every column, the same length, in stream order)."""
        if set(arrays) != set(self._cols):
            raise ValueError(f"columns must be {sorted(self._cols)}, got {sorted(arrays)}")
        lengths = {len(a) for a in arrays.values()}
        if len(lengths) != 1:
            raise ValueError("every column of a batch must have the same length")
        m = lengths.pop()
        if m == 0:
            return
        index = np.arange(self.seen, self.seen + m)
        self.seen += m
        take = index % self.stride == 0
        for k, a in arrays.items():
            a = np.asarray(a)
            if a.shape[1:] != self._shapes[k]:
                raise ValueError(f"column {k!r}: rows of shape {self._shapes[k]}, got {a.shape}")
            self._cols[k] = np.concatenate([self._cols[k], a[take].astype(self._cols[k].dtype)])
        self._compact()

    def resize(self, capacity: int) -> None:
        """Change the capacity (a smaller one thins the rows kept, evenly)."""
        if capacity < 2:
            raise ValueError("capacity must be >= 2")
        self.capacity = int(capacity)
        self._compact()

    def _compact(self) -> None:
        # The kept rows are the multiples of the stride; those of twice the stride are every
        # other one, starting with the first (row 0 of the stream is always kept).
        while len(self) > self.capacity:
            self._cols = {k: v[::2] for k, v in self._cols.items()}
            self.stride *= 2

    def arrays(self) -> dict[str, np.ndarray]:
        """The kept rows, in stream order (copies)."""
        return {k: v.copy() for k, v in self._cols.items()}
