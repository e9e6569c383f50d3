"""A block of buffered ticks stored column-wise (what :class:`~backend.storage.writer.
SampleWriter` holds between flushes), and its encodings for the write paths.

:meth:`SampleBatch.append` copies one tick in: its four vectors, cast to float32, into one
preallocated float32 array (one ``np.concatenate(..., out=)`` and one finiteness check), its
numbers and flags into one row of a preallocated structured array, and references to its
strings (``source``, ``sim_version``, and ``sim_state`` / ``info`` already encoded as JSON
text). Nothing per row is kept as a Python object of its own but the JSON text: a block is
a few fixed-size arrays, so the writer's memory is ``max_pending`` times about 400 bytes
plus that text.

At flush time a block becomes, without any Python loop over its vector or numeric
columns:

* :meth:`SampleBatch.columns` — one Python list per column of :data:`COLUMNS` (vectors as
  float32 bytes, JSON as text, None for NULL), what SQLite's ``executemany`` binds
  (``zip(*columns)``) and what the SQLAlchemy Core path turns into dicts;
* :meth:`SampleBatch.copy_binary` — the rows of a PostgreSQL binary ``COPY`` in the
  column order :data:`COPY_COLUMNS`, built by numpy (big-endian fields with their length
  words in one structured array per column group) and joined once.

Vectors of one block may differ in length (sessions of different platforms share the
writer); the common case — every row the same lengths — gathers each vector column in one
fancy-indexing pass, a mixed block slices row by row.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator, Mapping
from enum import Enum
from itertools import chain
from json.encoder import c_make_encoder, encode_basestring_ascii
from typing import Any

import numpy as np

from backend.storage.vector_dtype import VECTOR_DTYPE

# Column order of a row (the ``samples`` columns the writer fills; ``id`` is the database's).
COLUMNS: tuple[str, ...] = (
    "session_id",
    "episode_id",
    "tick",
    "frame_answered",
    "nominal_time",
    "wall_time",
    "perception",
    "demonstrator_action",
    "learner_action",
    "learner_confidence",
    "source",
    "confidence",
    "intervention",
    "applied_action",
    "demonstration_requested",
    "learned",
    "sim_state",
    "sim_version",
    "info",
)
JSON_COLUMNS = ("sim_state", "info")
_FLAGS = ("intervention", "demonstration_requested", "learned")
_BLOBS = ("perception", "learner_action", "applied_action")  # never NULL

# The fixed-width, never-NULL columns first (one structured array holds them and their
# length words), then the rest, each encoded as its own (length word + bytes) item.
_FIXED = (
    ("session_id", ">i4"),
    ("tick", ">i8"),
    ("nominal_time", ">f8"),
    ("wall_time", ">f8"),
    ("learner_confidence", ">f8"),
    ("confidence", ">f8"),
    ("intervention", "u1"),
    ("demonstration_requested", "u1"),
    ("learned", "u1"),
)
_VARIABLE = (
    "perception",
    "learner_action",
    "applied_action",
    "demonstrator_action",
    "episode_id",
    "frame_answered",
    "source",
    "sim_version",
    "sim_state",
    "info",
)
COPY_COLUMNS: tuple[str, ...] = tuple(c for c, _ in _FIXED) + _VARIABLE
assert sorted(COPY_COLUMNS) == sorted(COLUMNS)

# PostgreSQL binary COPY framing (https://www.postgresql.org/docs/current/sql-copy.html).
COPY_HEADER = b"PGCOPY\n\xff\r\n\x00" + struct.pack(">ii", 0, 0)
COPY_TRAILER = struct.pack(">h", -1)
_NULL = struct.pack(">i", -1)

# The types the binary encodings above assume, as the models compile them on PostgreSQL
# (the writer checks them at start-up, so a schema change cannot silently corrupt rows).
PG_TYPES: dict[str, str] = {
    "session_id": "INTEGER",
    "episode_id": "INTEGER",
    "tick": "BIGINT",
    "frame_answered": "BIGINT",
    "nominal_time": "FLOAT",
    "wall_time": "FLOAT(53)",
    "learner_confidence": "FLOAT",
    "confidence": "FLOAT",
    "intervention": "BOOLEAN",
    "demonstration_requested": "BOOLEAN",
    "learned": "BOOLEAN",
    "perception": "BYTEA",
    "learner_action": "BYTEA",
    "applied_action": "BYTEA",
    "demonstrator_action": "BYTEA",
    "source": "VARCHAR",
    "sim_version": "VARCHAR",
    "sim_state": "JSON",
    "info": "JSON",
}

# One row's numbers, flags and where its vectors are (offset into the float32 block and
# the four lengths; ``nd`` is 0 when there was no demonstration).
_RECORD = np.dtype(
    [
        ("session_id", "i8"),
        ("episode_id", "i8"),
        ("tick", "i8"),
        ("frame_answered", "i8"),
        ("nominal_time", "f8"),
        ("wall_time", "f8"),
        ("learner_confidence", "f8"),
        ("confidence", "f8"),
        ("intervention", "?"),
        ("demonstration_requested", "?"),
        ("learned", "?"),
        ("has_episode", "?"),
        ("has_frame", "?"),
        ("has_demo", "?"),
        ("offset", "i8"),
        ("np", "i4"),
        ("nl", "i4"),
        ("na", "i4"),
        ("nd", "i4"),
    ]
)
_FIXED_DTYPE = np.dtype(
    [("nfields", ">i2")] + [f for c, t in _FIXED for f in ((f"n_{c}", ">i4"), (c, t))]
)
_NFIELDS = len(COPY_COLUMNS)


def numpy_json_default(o: Any) -> Any:
    """``default`` for the JSON encoders: numpy scalars and arrays as Python numbers and
    lists; anything else is not serialisable (``TypeError``)."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


# The C encoder itself, made once: ``json.dumps`` / ``JSONEncoder.encode`` build one per
# call, a third of the cost for a tick's small ``info``. Without the circular-reference
# check (its memo would be shared between threads); a cycle ends in RecursionError.
_C_ENCODE = c_make_encoder(
    None, numpy_json_default, encode_basestring_ascii, None, ":", ",", False, False, False
)


def json_text(x: Mapping[str, Any] | None) -> str | None:
    """``x`` as compact ASCII JSON text (numpy scalars and arrays as numbers and lists),
    or None.

    Raises
    ------
    ValueError
        If ``x`` holds NaN/inf, something not serialisable, or a cycle.
    """
    if x is None:
        return None
    try:
        return "".join(_C_ENCODE(x, 0))
    except TypeError as exc:
        raise ValueError(str(exc)) from exc
    except RecursionError as exc:
        raise ValueError("circular or too deeply nested") from exc


# Enum members (``Source``) as their plain-str value: drivers bind an exact str directly
# but try adapters on a subclass (sqlite3: a failed attribute lookup or two per row).
_ENUM_TEXT: dict[Any, str] = {}


def _text(x: Any) -> str:
    try:
        return _ENUM_TEXT[x]
    except (KeyError, TypeError):
        pass
    value = getattr(x, "value", x)
    text = value if type(value) is str else str(value)
    if isinstance(x, Enum) and len(_ENUM_TEXT) < 1024:
        _ENUM_TEXT[x] = text
    return text


def _vector(v: Any) -> bytes:
    a = np.asarray(v, dtype=VECTOR_DTYPE)
    if a.ndim != 1:
        raise ValueError(f"a vector must be 1-D, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError("vector contains NaN or inf")
    return a.tobytes()


def vectors(
    perception: Any, learner: Any, applied: Any, demo: Any | None
) -> tuple[bytes, bytes, bytes, bytes | None]:
    """The four vectors of a tick as float32 bytes (``demo`` may be None), one by one,
    saying what is wrong with one that cannot be stored. A learner's NaN/inf output is
    logged as 0 (it never had control: its confidence counted as 0) rather than refusing
    the whole tick.

    Raises
    ------
    ValueError
        If a vector is not 1-D or (but the learner's) not finite.
    """
    la = np.asarray(learner, dtype=VECTOR_DTYPE)
    if la.ndim == 1 and not np.isfinite(la).all():
        la = np.nan_to_num(la, nan=0.0, posinf=0.0, neginf=0.0)
    return (
        _vector(perception),
        _vector(la),
        _vector(applied),
        None if demo is None else _vector(demo),
    )


def _items(a: np.ndarray) -> list[bytes]:
    """Each row of ``a`` (1-D structured, or 2-D) as one bytes object, in a C loop: the
    array viewed as opaque fixed-size records (``np.void`` keeps trailing zero bytes,
    ``S`` would drop them)."""
    a = np.ascontiguousarray(a)
    row = a.dtype.itemsize * (a.shape[1] if a.ndim == 2 else 1)
    return a.view(np.dtype((np.void, row))).ravel().tolist()


def _with_nulls(items: list[Any], present: np.ndarray, null: Any) -> list[Any]:
    if present.all():
        return items
    out = np.array(items, dtype=object) if items else np.empty(0, dtype=object)
    out[~present] = null
    return out.tolist()


class SampleBatch:
    """Up to ``capacity`` ticks, column-wise (see the module docstring). Not thread-safe:
    the writer appends under its lock and encodes a block only once it took it out of the
    buffer."""

    __slots__ = (
        "capacity",
        "info",
        "n",
        "rec",
        "sim_state",
        "sim_version",
        "source",
        "used",
        "vec",
    )

    def __init__(self, capacity: int, floats_per_row: int = 64) -> None:
        self.capacity = int(capacity)
        self.n = 0
        self.rec = np.zeros(self.capacity, dtype=_RECORD)
        self.vec = np.empty(self.capacity * floats_per_row, dtype=VECTOR_DTYPE)
        self.used = 0  # floats of ``vec`` in use
        self.source: list[str] = []
        self.sim_version: list[str] = []
        self.sim_state: list[str | None] = []
        self.info: list[str | None] = []

    def __len__(self) -> int:
        return self.n

    @property
    def full(self) -> bool:
        return self.n >= self.capacity

    def clear(self) -> None:
        """Empty it for reuse (the arrays are kept)."""
        self.n = self.used = 0
        self.source.clear()
        self.sim_version.clear()
        self.sim_state.clear()
        self.info.clear()

    def nbytes(self) -> int:
        """Bytes held: the arrays plus the JSON text."""
        text = sum(len(s) for s in self.info if s) + sum(len(s) for s in self.sim_state if s)
        return self.rec.nbytes + self.vec.nbytes + text

    def append(
        self,
        sample: Any,
        session_id: int,
        episode_id: int | None,
        sim_state: str | None,
        info: str | None,
    ) -> None:
        """Copy one tick in (``sim_state`` / ``info`` already as JSON text, see
        :func:`json_text`). The block must not be :attr:`full`.

        Raises
        ------
        ValueError
            If a vector is not finite or 1-D, or a field has the wrong type; nothing is
            stored then.
        """
        p = sample.perception
        la = sample.learner_action
        aa = sample.applied_action
        d = sample.demonstrator_action
        o = self.used
        try:
            lp, ll, lap = len(p), len(la), len(aa)
            ld = 0 if d is None else len(d)
            w = lp + ll + lap + ld
            if o + w > self.vec.size:
                self._grow(o + w)
            v = self.vec[o : o + w]
            np.concatenate((p, la, aa) if d is None else (p, la, aa, d), out=v)
            # One dot product is finite iff every value is (short of |x| > 1.8e19, where
            # the exact check below decides): NaN and inf, including float64 values that
            # overflow float32 in the cast, make it inf or NaN.
            ok = math.isfinite(v.dot(v)) or bool(np.isfinite(v).all())
        except (ValueError, TypeError):
            ok = False
        if not ok:
            lp, ll, lap, ld, w = self._append_checked(p, la, aa, d, o)
        frame = sample.demonstrator_frame
        source = sample.source
        try:
            self.rec[self.n] = (
                session_id,
                0 if episode_id is None else episode_id,
                sample.tick,
                0 if frame is None else frame,
                sample.nominal_time,
                sample.wall_time,
                sample.learner_confidence,
                sample.confidence,
                sample.intervention,
                sample.demonstration_requested,
                sample.learned,
                episode_id is not None,
                frame is not None,
                d is not None,
                o,
                lp,
                ll,
                lap,
                ld,
            )
        except (TypeError, ValueError, OverflowError) as exc:
            raise ValueError(f"tick {sample.tick}: {exc}") from exc
        self.source.append(source if type(source) is str else _text(source))
        version = sample.sim_version
        self.sim_version.append(version if type(version) is str else str(version))
        self.sim_state.append(sim_state)
        self.info.append(info)
        self.n += 1
        self.used = o + w

    def _append_checked(self, p: Any, la: Any, aa: Any, d: Any, o: int) -> tuple[int, ...]:
        # The slow path: each vector on its own (raises with the reason, zeroes a broken
        # learner's NaN output), then copied in.
        parts = vectors(p, la, aa, d)
        raw = b"".join(x for x in parts if x is not None)
        w = len(raw) // VECTOR_DTYPE.itemsize
        if o + w > self.vec.size:
            self._grow(o + w)
        self.vec[o : o + w] = np.frombuffer(raw, dtype=VECTOR_DTYPE)
        lens = [0 if x is None else len(x) // VECTOR_DTYPE.itemsize for x in parts]
        return (*lens, w)

    def _grow(self, need: int) -> None:
        vec = np.empty(max(need, 2 * self.vec.size), dtype=VECTOR_DTYPE)
        vec[: self.used] = self.vec[: self.used]
        self.vec = vec

    def state(self) -> tuple[Any, ...]:
        """What :meth:`from_state` rebuilds the block from (its rows only, not its spare
        capacity): a few arrays and lists of strings, cheap to pickle in bulk (the SQLite
        writer process, :mod:`backend.storage.sqlite_process`)."""
        n = self.n
        return (
            self.rec[:n],
            self.vec[: self.used],
            self.source,
            self.sim_version,
            self.sim_state,
            self.info,
        )

    @classmethod
    def from_state(cls, state: tuple[Any, ...]) -> SampleBatch:
        """The block :meth:`state` described (full: for encoding, not appending)."""
        rec, vec, source, sim_version, sim_state, info = state
        b = cls.__new__(cls)
        b.capacity = b.n = len(rec)
        b.rec, b.vec, b.used = rec, vec, len(vec)
        b.source, b.sim_version, b.sim_state, b.info = source, sim_version, sim_state, info
        return b

    # -- encodings -------------------------------------------------------------------------
    def _vector_columns(self) -> tuple[np.ndarray, list[np.ndarray | list[bytes]]]:
        """Per vector column (perception, learner, applied, demo): a 2-D float32 array of
        every row when all rows have the same length, else a list of bytes per row. The
        demo column holds only the rows with a demonstration. Also the demo mask."""
        r = self.rec[: self.n]
        has_demo = r["has_demo"]
        off = r["offset"]
        lp, ll, la, ld = r["np"], r["nl"], r["na"], r["nd"]
        starts = (off, off + lp, off + lp + ll, off + lp + ll + la)
        out: list[np.ndarray | list[bytes]] = []
        for k, lens in enumerate((lp, ll, la, ld)):
            st = starts[k]
            if k == 3:
                st, lens = st[has_demo], lens[has_demo]
            if lens.size and (lens == lens[0]).all():
                out.append(self.vec[st[:, None] + np.arange(lens[0])])
            elif not lens.size:
                out.append(np.empty((0, 0), dtype=VECTOR_DTYPE))
            else:
                buf = memoryview(self.vec)
                spans = zip(st.tolist(), lens.tolist(), strict=True)
                out.append([buf[a : a + b].tobytes() for a, b in spans])
        return has_demo, out

    def columns(self) -> dict[str, list[Any]]:
        """One list per column of :data:`COLUMNS`: Python ints, floats and bools, vectors
        as float32 bytes, JSON as text, None for NULL."""
        r = self.rec[: self.n]
        has_demo, (p, la, aa, d) = self._vector_columns()

        def blobs(x: np.ndarray | list[bytes]) -> list[bytes]:
            return x if isinstance(x, list) else _items(x)

        demo: list[Any] = [None] * self.n
        if has_demo.all():
            demo = blobs(d)
        elif has_demo.any():
            arr = np.empty(self.n, dtype=object)
            arr[has_demo] = blobs(d)
            demo = arr.tolist()
        return {
            "session_id": r["session_id"].tolist(),
            "episode_id": _with_nulls(r["episode_id"].tolist(), r["has_episode"], None),
            "tick": r["tick"].tolist(),
            "frame_answered": _with_nulls(r["frame_answered"].tolist(), r["has_frame"], None),
            "nominal_time": r["nominal_time"].tolist(),
            "wall_time": r["wall_time"].tolist(),
            "perception": blobs(p),
            "demonstrator_action": demo,
            "learner_action": blobs(la),
            "learner_confidence": r["learner_confidence"].tolist(),
            "source": list(self.source),
            "confidence": r["confidence"].tolist(),
            "intervention": r["intervention"].tolist(),
            "applied_action": blobs(aa),
            "demonstration_requested": r["demonstration_requested"].tolist(),
            "learned": r["learned"].tolist(),
            "sim_state": list(self.sim_state),
            "sim_version": list(self.sim_version),
            "info": list(self.info),
        }

    def rows(self) -> list[tuple[Any, ...]]:
        """The rows as tuples in :data:`COLUMNS` order."""
        cols = self.columns()
        return list(zip(*(cols[c] for c in COLUMNS), strict=True))

    def sqlite_rows(self) -> Iterator[tuple[Any, ...]]:
        """The rows as :meth:`rows` has them, made for sqlite3 to bind: flags as ints and
        vectors as ``bytearray`` (SQLite stores the same integer 0/1 and the same BLOB).
        The driver binds an exact int, float, str or bytearray directly but sends a
        ``bool``, ``bytes`` or None through its adapter lookup first (a tuple key, a dict
        lookup and two attribute lookups each): that was a third of the INSERT's cost for
        a row's three flags and four vectors. An iterator, so the driver can bind each
        row tuple as it is made and none is held (nor counted by the garbage collector)."""
        cols = self.columns()
        r = self.rec[: self.n]
        for c in _FLAGS:
            cols[c] = r[c].view(np.uint8).tolist()
        for c in _BLOBS:
            cols[c] = list(map(bytearray, cols[c]))
        cols["demonstrator_action"] = [
            None if b is None else bytearray(b) for b in cols["demonstrator_action"]
        ]
        return zip(*(cols[c] for c in COLUMNS), strict=True)

    def copy_binary(self, text_cache: dict[str, bytes]) -> bytes:
        """The rows as PostgreSQL binary ``COPY`` tuples, columns in :data:`COPY_COLUMNS`
        order (no file header or trailer: :data:`COPY_HEADER`, :data:`COPY_TRAILER`).
        ``text_cache`` keeps the encoded items of repeated strings (``source``,
        ``sim_version``) across blocks."""
        n = self.n
        if n == 0:
            return b""
        r = self.rec[:n]
        fixed = np.empty(n, dtype=_FIXED_DTYPE)
        fixed["nfields"] = _NFIELDS
        for c, t in _FIXED:
            fixed[f"n_{c}"] = np.dtype(t).itemsize
            fixed[c] = r[c]
        has_demo, vecs = self._vector_columns()
        items: list[list[bytes]] = [_items(fixed)]
        for k, x in enumerate(vecs):
            if isinstance(x, list):
                col = [struct.pack(">i", len(b)) + b for b in x]
            else:
                rec = np.empty(x.shape[0], dtype=[("n", ">i4"), ("v", VECTOR_DTYPE, x.shape[1:])])
                rec["n"] = x.shape[1] * VECTOR_DTYPE.itemsize
                rec["v"] = x
                col = _items(rec)
            if k == 3 and not has_demo.all():
                arr = np.full(n, _NULL, dtype=object)
                arr[has_demo] = col
                col = arr.tolist()
            items.append(col)
        for c, t, has in (
            ("episode_id", ">i4", "has_episode"),
            ("frame_answered", ">i8", "has_frame"),
        ):
            rec = np.empty(n, dtype=[("n", ">i4"), ("v", t)])
            rec["n"] = np.dtype(t).itemsize
            rec["v"] = r[c]
            items.append(_with_nulls(_items(rec), r[has], _NULL))
        for strings in (self.source, self.sim_version):
            for s in set(strings).difference(text_cache):
                b = s.encode()
                text_cache[s] = struct.pack(">i", len(b)) + b
            items.append(list(map(text_cache.__getitem__, strings)))
        for texts in (self.sim_state, self.info):
            items.append([_NULL if s is None else _text_item(s) for s in texts])
        return b"".join(chain.from_iterable(zip(*items, strict=True)))


def _text_item(s: str) -> bytes:
    # json's binary form is its text (jsonb's would start with a version byte).
    b = s.encode()
    return _pack_length(len(b)) + b


_pack_length = struct.Struct(">i").pack
