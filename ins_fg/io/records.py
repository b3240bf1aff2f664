"""JSON records held as columns: :class:`RecordTable`.

A month-long log holds millions of messages on its 1 Hz JSON topics (``/log``, ``/heading``);
kept as one Python dict each they take gigabytes. :func:`ins_fg.io.mcap_log.read_log` keeps
every JSON topic it does not turn into arrays as a :class:`RecordTable` instead: one numpy
array per field (a float, int or bool per record, or a fixed-shape list of them), a single
value for a field that never changes (a string such as ``"kind": "em"``), nested objects as
tables of their own, and anything irregular (strings that vary, ragged lists) as an object
array. Records whose value does not fit the field's array (a ``null`` among numbers, an int
among floats) are kept aside, exactly. The table reads as the sequence of dicts it stands
for: ``len``, iteration, indexing and slicing give the same records (a fresh dict per access)
with the same keys in the same order, the same Python types and values; :meth:`RecordTable.column`
gives a field as an array without making any dict.

:func:`column` and :func:`select` do the same for a table or a plain list of dicts, so that
code reading a log's topics takes either.
"""
from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from itertools import chain
from operator import itemgetter
from typing import Any, Iterable, Iterator

import numpy as np
from numpy.typing import NDArray


class _AbsentType:
    """The value of a field a record does not have (not JSON ``null``: that is ``None``)."""

    __slots__ = ()

    def __repr__(self) -> str:
        return "<absent>"


_ABSENT = _AbsentType()
_NO_DEFAULT = object()
_DTYPES = {float: np.float64, int: np.int64, bool: np.bool_}
_LEAF = {"f": float, "i": int, "b": bool}
ITER_BLOCK = 8192
"""Records an iteration over a :class:`RecordTable` makes from its columns at a time."""


class _Column:
    """One field of a table, for every row (the rows without the field hold a placeholder).

    ``kind``: ``"const"`` (``data`` the one value of every row), ``"array"`` (``data`` an
    ndarray (n, ...) of float64, int64 or bool; a row reads as ``data[i].tolist()``),
    ``"object"`` (``data`` an object ndarray (n,) of the values themselves) or ``"table"``
    (``data`` a :class:`RecordTable` of the nested objects). ``ov_idx`` (sorted int64) and
    ``ov_val``: rows whose value is not what ``data`` holds, and their values.
    """

    __slots__ = ("kind", "data", "ov_idx", "ov_val")

    def __init__(self, kind: str, data, ov_idx: NDArray | None = None, ov_val: list | None = None) -> None:
        self.kind = kind
        self.data = data
        if ov_idx is not None and not len(ov_idx):
            ov_idx = ov_val = None
        self.ov_idx = None if ov_idx is None else np.asarray(ov_idx, np.int64)
        self.ov_val = ov_val

    def __getstate__(self):
        return (self.kind, self.data, self.ov_idx, self.ov_val)

    def __setstate__(self, s) -> None:
        self.kind, self.data, self.ov_idx, self.ov_val = s

    @property
    def nbytes(self) -> int:
        n = 0 if self.ov_idx is None else self.ov_idx.nbytes + 8 * len(self.ov_val)
        return n + (0 if self.kind == "const" else self.data.nbytes)

    def value(self, i: int):
        """Row ``i``'s value (``i`` in range, not negative)."""
        oi = self.ov_idx
        if oi is not None:
            j = int(np.searchsorted(oi, i))
            if j < len(oi) and oi[j] == i:
                return self.ov_val[j]
        k = self.kind
        if k == "const":
            return self.data
        if k == "array":
            return self.data[i].tolist()
        return self.data[i]

    def values(self, a: int, b: int) -> list:
        """Rows ``[a, b)`` as a list of Python values."""
        k = self.kind
        if k == "const":
            out = [self.data] * (b - a)
        elif k == "array":
            out = self.data[a:b].tolist()
        elif k == "object":
            out = list(self.data[a:b])
        else:
            out = list(self.data[a:b])
        oi = self.ov_idx
        if oi is not None:
            lo, hi = np.searchsorted(oi, [a, b])
            ov = self.ov_val
            for j, i in zip(range(lo, hi), oi[lo:hi].tolist()):
                out[i - a] = ov[j]
        return out

    def sub(self, sel) -> "_Column":
        """The rows ``sel`` (a slice of step 1, or an int index array)."""
        data = self.data if self.kind == "const" else self.data[sel]
        oi = self.ov_idx
        if oi is None:
            return _Column(self.kind, data)
        if isinstance(sel, slice):
            lo, hi = np.searchsorted(oi, [sel.start, sel.stop])
            return _Column(self.kind, data, oi[lo:hi] - sel.start, self.ov_val[lo:hi])
        pos = np.minimum(np.searchsorted(oi, sel), len(oi) - 1)
        hit = oi[pos] == sel
        ov = self.ov_val
        return _Column(self.kind, data, np.nonzero(hit)[0], [ov[j] for j in pos[hit].tolist()])


def _exact_array(rows: list) -> NDArray | None:
    """``rows`` (lists) as one float64, int64 or bool array if they are regular and every leaf is
    of the one Python type the dtype gives back (so ``tolist()`` returns them exactly); else None."""
    try:
        arr = np.array(rows)
    except (ValueError, OverflowError, TypeError):
        return None
    want = _LEAF.get(arr.dtype.kind)
    if want is None or arr.dtype.itemsize not in (1, 8) or arr.ndim < 2:
        return None
    leaves: Iterable = rows
    for _ in range(arr.ndim - 1):
        leaves = chain.from_iterable(leaves)
    if not set(map(type, leaves)) <= {want}:
        return None
    return arr


def _build(vals: list) -> _Column:
    """A column from one value per row (:data:`_ABSENT` where the row has no such field)."""
    n = len(vals)
    types = set(map(type, vals))
    if len(types) == 1 and _AbsentType not in types:
        T, pure = types.pop(), True
    else:
        counts = Counter(map(type, vals))
        counts.pop(_AbsentType, None)
        if not counts:
            return _Column("const", None)
        T, pure = max(counts, key=counts.__getitem__), False
    odd = None if pure else [i for i, v in enumerate(vals) if type(v) is not T and v is not _ABSENT]

    def overrides():
        return (None, None) if not odd else (np.array(odd, np.int64), [vals[i] for i in odd])

    if T in (str, bool, int, type(None)):  # one value throughout: kept once
        u = set(vals) if pure else {v for v in vals if type(v) is T}
        if len(u) == 1:
            return _Column("const", next(iter(u)), *overrides())
    if T in _DTYPES:
        fill = T()
        prim = vals if pure else [v if type(v) is T else fill for v in vals]
        try:
            return _Column("array", np.array(prim, _DTYPES[T]), *overrides())
        except OverflowError:  # an int beyond int64
            pass
    elif T is list:
        rows = vals if pure else [v for v in vals if type(v) is list]
        arr = _exact_array(rows)
        if arr is not None:
            if pure:
                return _Column("array", arr)
            full = np.zeros((n,) + arr.shape[1:], arr.dtype)
            full[np.array([i for i, v in enumerate(vals) if type(v) is list], np.int64)] = arr
            return _Column("array", full, *overrides())
    elif T is dict:
        nested = RecordTable.from_records(vals if pure else [v if type(v) is dict else {} for v in vals])
        return _Column("table", nested, *overrides())
    intern: dict = {}
    obj = np.fromiter((intern.setdefault(v, v) if type(v) is str else None if v is _ABSENT else v for v in vals),
                      object, n)
    return _Column("object", obj)


def _values_absent(t: "RecordTable", key: str) -> list:
    """Table ``t``'s values of ``key``, :data:`_ABSENT` in the rows without it."""
    n = len(t)
    col = t._cols.get(key)
    if col is None:
        return [_ABSENT] * n
    vals = col.values(0, n)
    has = t.has(key)
    if not has.all():
        for i in np.nonzero(~has)[0].tolist():
            vals[i] = _ABSENT
    return vals


def _concat_columns(tables: list["RecordTable"], key: str) -> _Column:
    segs = [t._cols.get(key) for t in tables]
    lens = [len(t) for t in tables]
    offs = np.cumsum([0] + lens[:-1])
    real = [s for s in segs if s is not None]
    kinds = {s.kind for s in real}

    def ov():
        idx = [s.ov_idx + o for s, o in zip(segs, offs) if s is not None and s.ov_idx is not None]
        if not idx:
            return None, None
        return np.concatenate(idx), [v for s in segs if s is not None and s.ov_idx is not None for v in s.ov_val]

    if kinds == {"const"} and len({(type(s.data), s.data) for s in real}) == 1:
        return _Column("const", real[0].data, *ov())
    if kinds == {"array"} and len({(s.data.dtype, s.data.shape[1:]) for s in real}) == 1:
        d0 = real[0].data
        parts = [s.data if s is not None else np.zeros((m,) + d0.shape[1:], d0.dtype) for s, m in zip(segs, lens)]
        return _Column("array", np.concatenate(parts), *ov())
    if kinds == {"object"}:
        parts = [s.data if s is not None else np.full(m, None, object) for s, m in zip(segs, lens)]
        return _Column("object", np.concatenate(parts))
    if kinds == {"table"}:
        parts = [s.data if s is not None else RecordTable.from_records([{}] * m) for s, m in zip(segs, lens)]
        return _Column("table", RecordTable.concat(parts), *ov())
    return _build(list(chain.from_iterable(_values_absent(t, key) for t in tables)))


class RecordTable(Sequence):
    """The records of a JSON topic held as columns; reads as a sequence of dicts.

    Indexing with an int gives a fresh dict (mutating it does not change the table); a slice, a
    boolean mask or an index array gives a table of those records (views of the columns where
    it can). Equality with any sequence of dicts is record by record, as for a list. Values of
    fields kept as object arrays (irregular lists, nested values that vary in shape) are the
    table's own objects: do not mutate them.

    Build one with :meth:`from_records` or :meth:`concat`; read a field with :meth:`column`.
    """

    def __init__(self, n: int, layouts: list[tuple[str, ...]], lid: NDArray | None, cols: dict[str, _Column]) -> None:
        self._n = int(n)
        self._layouts = layouts       # the key orders of the records (one, usually)
        self._lid = lid               # each record's layout, None: all the first
        self._cols = cols

    def __getstate__(self):
        return (self._n, self._layouts, self._lid, self._cols)

    def __setstate__(self, s) -> None:
        self._n, self._layouts, self._lid, self._cols = s

    # ------------------------------------------------------------------ building
    @classmethod
    def from_records(cls, recs: list[dict]) -> "RecordTable":
        """The table of a list of dicts (their keys, values and key order exactly)."""
        n = len(recs)
        if not n:
            return cls(0, [], None, {})
        distinct = set(map(tuple, recs))
        if len(distinct) == 1:  # the usual case: every record has the same keys in the same order
            layouts, ids = [distinct.pop()], None
        else:
            lay: dict[tuple, int] = {}
            ids = [lay.setdefault(tuple(r), len(lay)) for r in recs]
            layouts = list(lay)
        keys = list(dict.fromkeys(chain.from_iterable(layouts)))
        cols = {}
        for k in keys:
            vals = list(map(itemgetter(k), recs)) if ids is None else [r.get(k, _ABSENT) for r in recs]
            cols[k] = _build(vals)
        return cls(n, layouts, None if ids is None else _small_ids(ids, len(layouts)), cols)

    @classmethod
    def concat(cls, tables: list["RecordTable"]) -> "RecordTable":
        """The records of several tables, one after the other."""
        tables = [t for t in tables if len(t)]
        if not tables:
            return cls(0, [], None, {})
        if len(tables) == 1:
            return tables[0]
        lay: dict[tuple, int] = {}
        for t in tables:
            for L in t._layouts:
                lay.setdefault(L, len(lay))
        layouts = list(lay)
        if len(layouts) == 1:
            lid = None
        else:
            parts = []
            for t in tables:
                m = np.array([lay[L] for L in t._layouts], np.int64)
                parts.append(m[t._lid] if t._lid is not None else np.full(len(t), m[0]))
            lid = _small_ids(np.concatenate(parts), len(layouts))
        keys = list(dict.fromkeys(chain.from_iterable(layouts)))
        return cls(sum(map(len, tables)), layouts, lid, {k: _concat_columns(tables, k) for k in keys})

    # ------------------------------------------------------------------ the sequence
    def __len__(self) -> int:
        return self._n

    def _record(self, i: int) -> dict:
        keys = self._layouts[0 if self._lid is None else self._lid[i]]
        cols = self._cols
        return {k: cols[k].value(i) for k in keys}

    def __getitem__(self, idx):
        if isinstance(idx, slice):
            a, b, step = idx.indices(self._n)
            if step == 1:
                return self._sub(slice(a, max(a, b)))
            return self._sub(np.arange(a, b, step, dtype=np.int64))
        if isinstance(idx, (int, np.integer)):
            i = int(idx)
            if i < 0:
                i += self._n
            if not 0 <= i < self._n:
                raise IndexError("RecordTable index out of range")
            return self._record(i)
        return self.take(idx)

    def take(self, sel) -> "RecordTable":
        """The records at ``sel``: a boolean mask (n,) or an array of indices."""
        sel = np.asarray(sel)
        if sel.dtype == bool:
            if sel.shape != (self._n,):
                raise IndexError(f"a mask of shape {sel.shape} for a table of {self._n} records")
            sel = np.nonzero(sel)[0]
        elif sel.size == 0:
            sel = sel.astype(np.int64)
        elif sel.dtype.kind not in "iu":
            raise TypeError(f"RecordTable indices must be integers, a slice or a boolean mask, not {sel.dtype}")
        sel = np.where(sel < 0, sel + self._n, sel).astype(np.int64)
        if sel.size and (sel.min() < 0 or sel.max() >= self._n):
            raise IndexError("RecordTable index out of range")
        return self._sub(sel)

    def _sub(self, sel) -> "RecordTable":
        n = (sel.stop - sel.start) if isinstance(sel, slice) else len(sel)
        if not n:
            return RecordTable(0, [], None, {})
        return RecordTable(n, self._layouts, None if self._lid is None else self._lid[sel],
                           {k: c.sub(sel) for k, c in self._cols.items()})

    def __iter__(self) -> Iterator[dict]:
        n, cols, layouts, lid = self._n, self._cols, self._layouts, self._lid
        for a in range(0, n, ITER_BLOCK):
            b = min(n, a + ITER_BLOCK)
            if lid is None:
                keys = layouts[0]
                if not keys:
                    for _ in range(b - a):
                        yield {}
                    continue
                lists = [cols[k].values(a, b) for k in keys]
                for row in zip(*lists):
                    yield dict(zip(keys, row))
            else:
                vals = {k: c.values(a, b) for k, c in cols.items()}
                for j, li in enumerate(lid[a:b].tolist()):
                    yield {k: vals[k][j] for k in layouts[li]}

    def __eq__(self, other) -> bool:
        if other is self:
            return True
        if isinstance(other, (str, bytes)) or not isinstance(other, Sequence):
            return NotImplemented
        if len(other) != self._n:
            return False
        return all(a == b for a, b in zip(self, other))

    __hash__ = None  # type: ignore[assignment]

    def __add__(self, other):
        """Concatenation with a list or another table gives a list of dicts, as lists do."""
        if isinstance(other, (list, RecordTable)):
            return list(self) + list(other)
        return NotImplemented

    def __radd__(self, other):
        if isinstance(other, list):
            return other + list(self)
        return NotImplemented

    def __repr__(self) -> str:
        return f"RecordTable({self._n} records, fields {self.keys()})"

    # ------------------------------------------------------------------ columns
    def keys(self) -> list[str]:
        """Every field any record has, in the order they first appear."""
        return list(self._cols)

    def layout(self, i: int) -> tuple[str, ...]:
        """Record ``i``'s keys, in order."""
        return self._layouts[0 if self._lid is None else self._lid[i]]

    def has(self, key: str) -> NDArray:
        """Which records have ``key``, (n,) bool."""
        if self._lid is None:
            return np.full(self._n, bool(self._layouts) and key in self._layouts[0])
        return np.array([key in L for L in self._layouts])[self._lid]

    def column(self, key: str, default: Any = _NO_DEFAULT, dtype=None) -> NDArray:
        """Field ``key`` of every record as an array: ``np.array([r[key] for r in table], dtype)``,
        or with ``default`` ``np.array([r.get(key, default) ...], dtype)`` (so with
        ``dtype=float`` a JSON ``null`` reads as NaN, and a string raises ValueError), made
        from the columns without any dict (a copy: the caller may write to it).

        Raises
        ------
        KeyError
            A record lacks ``key`` and no ``default`` is given.
        """
        n = self._n
        col = self._cols.get(key)
        has = self.has(key) if col is not None else np.zeros(n, bool)
        every = bool(has.all())
        if not every and default is _NO_DEFAULT:
            raise KeyError(key)
        if col is not None and col.kind == "array":
            plain = col.ov_idx is None and every
            if dtype is None and plain:
                return col.data.copy()
            dt = None if dtype is None else np.dtype(dtype)
            if dt is not None and dt.kind == "f" and (plain or col.data.ndim == 1):  # as numpy converts the values
                out = col.data.astype(dt)
                if col.ov_idx is not None:
                    out[col.ov_idx] = np.array(col.ov_val, dt)
                if not every:
                    out[~has] = np.array(default, dt)
                return out
        vals = [default] * n if col is None else col.values(0, n)
        if col is not None and not every:
            for i in np.nonzero(~has)[0].tolist():
                vals[i] = default
        return np.array(vals, dtype)

    def _set_rows(self, key: str, rows: NDArray, values: NDArray) -> None:
        """Give records ``rows`` (int indices) field ``key`` = ``values`` (float64): in place if
        they have it, appended to their keys if not (as ``rec[key] = value`` does). The
        columns are replaced, not written to (a table may share them with another)."""
        if not len(rows):
            return
        has = self.has(key)
        col = self._cols.get(key)
        if col is not None and col.kind == "array" and col.data.dtype == np.float64 and col.data.ndim == 1:
            data = col.data.copy()
            data[rows] = values
            oi, ov = col.ov_idx, col.ov_val
            if oi is not None:
                keep = ~np.isin(oi, rows)
                oi, ov = oi[keep], [v for v, k in zip(ov, keep.tolist()) if k]
            self._cols[key] = _Column("array", data, oi, ov)
        else:
            vals = _values_absent(self, key)
            for i, v in zip(rows.tolist(), np.asarray(values, np.float64).tolist()):
                vals[i] = v
            self._cols[key] = _build(vals)
        lack = rows[~has[rows]]
        if not len(lack):
            return
        layouts = list(self._layouts)
        lid = np.zeros(self._n, np.int64) if self._lid is None else self._lid.astype(np.int64)
        lay = {L: j for j, L in enumerate(layouts)}
        for j in np.unique(lid[lack]).tolist():
            new = layouts[j] + (key,)
            if new not in lay:
                lay[new] = len(layouts)
                layouts.append(new)
            m = lack[lid[lack] == j]
            lid[m] = lay[new]
        used = np.unique(lid)
        if len(used) == 1:
            self._layouts, self._lid = [layouts[int(used[0])]], None
        else:
            self._layouts, self._lid = layouts, _small_ids(lid, len(layouts))

    @property
    def nbytes(self) -> int:
        """Bytes held in the columns' arrays (the kept-aside values counted at 8 bytes each)."""
        return sum(c.nbytes for c in self._cols.values()) + (0 if self._lid is None else self._lid.nbytes)


def _small_ids(ids, n_layouts: int) -> NDArray | None:
    if n_layouts <= 1:
        return None
    return np.asarray(ids, np.uint8 if n_layouts < 256 else np.int32)


def column(recs: Sequence[dict], key: str, default: Any = _NO_DEFAULT, dtype=None) -> NDArray:
    """Field ``key`` of records as an array, for a :class:`RecordTable` (no dict made) or a
    list of dicts alike: ``np.array([r[key] for r in recs], dtype)``, or with ``default``
    ``np.array([r.get(key, default) for r in recs], dtype)``."""
    if isinstance(recs, RecordTable):
        return recs.column(key, default, dtype)
    if default is _NO_DEFAULT:
        return np.array([r[key] for r in recs], dtype)
    return np.array([r.get(key, default) for r in recs], dtype)


def select(recs: Sequence[dict], keep: NDArray):
    """The records where the boolean mask ``keep`` is True: a :class:`RecordTable` of a table,
    a list of a list."""
    if isinstance(recs, RecordTable):
        return recs.take(np.asarray(keep, bool))
    return [r for r, k in zip(recs, np.asarray(keep, bool).tolist()) if k]
