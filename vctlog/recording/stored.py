"""Rasters kept on disk: a long recording's columns, a file each, read back a stretch of rows
at a time, so that reading, validating and estimating a 24 h recording does not hold its
frames (some 27 MB an hour) in memory.

A :class:`StoredFrame` answers the few questions the readers, the validation and ingest ask of a
raster's frame (``columns``, ``height``, a whole column, a slice of rows) as a polars frame
does; :class:`FrameStore` writes one a column at a time.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl

_DTYPES = {pl.Float64: np.dtype("<f8"), pl.Boolean: np.dtype("?")}


@dataclass(frozen=True)
class StoredFrame:
    """A frame of Float64 and Boolean columns in ``folder``, one raw little-endian file a
    column, of ``height`` rows. A float column's NaN reads back as null, as the validated
    rasters hold their dropouts; the files live as long as the folder (its owner removes it).

    Examples
    --------
    >>> import tempfile, numpy as np
    >>> folder = tempfile.TemporaryDirectory()
    >>> store = FrameStore(folder.name)
    >>> store.add("time_s", np.array([0.0, 0.01, 0.02]))
    >>> store.add("ivo_deg", np.array([10.0, np.nan, 11.0]))
    >>> frame = store.frame()
    >>> frame.height, frame.columns
    (3, ['time_s', 'ivo_deg'])
    >>> frame.slice(1, 2)["ivo_deg"].to_list()
    [None, 11.0]
    >>> folder.cleanup()
    """

    folder: Path
    dtypes: tuple[tuple[str, pl.DataType], ...]
    height: int

    @property
    def columns(self) -> list[str]:
        """The column names, in order."""
        return [name for name, _ in self.dtypes]

    def __getitem__(self, name: str) -> pl.Series:
        """The whole column ``name``."""
        return self._column(name, 0, self.height)

    def array(self, name: str) -> np.ndarray:
        """The whole column ``name`` as an array (a float column's nulls NaN), read without the
        copy a Series would make."""
        kind = _DTYPES[self._dtype(name)]
        return np.fromfile(self.folder / f"{name}.bin", dtype=kind)

    def sorted_column(self, name: str) -> StoredColumn:
        """The float column ``name``, sorted (a raster's times), left in its file and read a
        stretch at a time (:class:`StoredColumn`)."""
        if self._dtype(name) != pl.Float64:
            raise TypeError(f"{name} is not a float column")
        return StoredColumn(self.folder / f"{name}.bin", self.height)

    def slice(self, offset: int, length: int | None = None) -> pl.DataFrame:
        """Rows ``offset`` to ``offset + length - 1`` (to the end when ``length`` is None), in
        memory; rows beyond the frame are left out, and a negative offset or length counts as 0
        (not from the end, as :meth:`polars.DataFrame.slice` counts them)."""
        offset = min(max(offset, 0), self.height)
        length = self.height - offset if length is None else min(max(length, 0), self.height - offset)
        return pl.DataFrame([self._column(name, offset, length) for name in self.columns])

    def to_frame(self) -> pl.DataFrame:
        """Every row, in memory."""
        return self.slice(0)

    def _dtype(self, name: str) -> pl.DataType:
        dtype = dict(self.dtypes).get(name)
        if dtype is None:
            raise pl.exceptions.ColumnNotFoundError(f"{name!r} is not a column of {self.columns}")
        return dtype

    def _column(self, name: str, offset: int, length: int) -> pl.Series:
        dtype = self._dtype(name)
        values = _stretch(self.folder / f"{name}.bin", _DTYPES[dtype], offset, length)
        return pl.Series(name, values, dtype=dtype, nan_to_null=dtype == pl.Float64)


def _stretch(path: Path, kind: np.dtype, offset: int, count: int) -> np.ndarray:
    """Values ``offset`` to ``offset + count - 1`` of a column's file (fewer at its end)."""
    with open(path, "rb") as f:
        return np.fromfile(f, dtype=kind, count=count, offset=offset * kind.itemsize)


class StoredColumn:
    """A sorted float column (s) left in its file ``path`` of ``size`` values, read a stretch
    at a time: as much of an array's interface as the passes over a long recording's times
    ask for (``size``, ``t[i]``, ``t[a:b]``, :meth:`searchsorted`), so that they take either.
    With ``decimals``, every value reads rounded to that many decimals (as polars rounds).
    """

    INDEX_EVERY = 1 << 12
    """Values per entry of the in-memory index that :meth:`searchsorted` narrows by."""
    _READ_BLOCK = 1 << 20

    def __init__(self, path: Path, size: int, decimals: int | None = None):
        self.path, self.size, self.decimals = Path(path), size, decimals
        self._index: np.ndarray | None = None

    ndim = 1

    @property
    def shape(self) -> tuple[int]:
        return (self.size,)

    def __len__(self) -> int:
        return self.size

    def rounded(self, decimals: int) -> StoredColumn:
        """The same column, each value read rounded to ``decimals``."""
        return StoredColumn(self.path, self.size, decimals)

    def __getitem__(self, key: int | slice) -> float | np.ndarray:
        if isinstance(key, slice):
            start, stop, step = key.indices(self.size)
            if step != 1:
                raise ValueError("a stored column is read in stretches of consecutive values")
            return self._read(start, max(stop - start, 0))
        i = key + self.size if key < 0 else key
        if not 0 <= i < self.size:
            raise IndexError(f"index {key} is out of a column of {self.size}")
        return float(self._read(i, 1)[0])

    def searchsorted(self, values: float | np.ndarray, side: str = "left") -> int | np.ndarray:
        """Where ``values`` go among the column's values, as :func:`numpy.searchsorted`: the
        index narrows each to a stretch of :attr:`INDEX_EVERY` values, read from the file."""
        index = self._sparse_index()
        every = self.INDEX_EVERY
        found = []
        for v in np.atleast_1d(values):
            # index[j-1] (the value at (j-1)·every) lies before v and index[j] not, so v goes
            # after (j-1)·every and at or before j·every
            j = int(index.searchsorted(v, side=side))
            lo, hi = max(j - 1, 0) * every, min(j * every, self.size)
            found.append(lo + int(self._read(lo, hi - lo).searchsorted(v, side=side)))
        return found[0] if np.ndim(values) == 0 else np.array(found, dtype=np.intp)

    def _sparse_index(self) -> np.ndarray:
        if self._index is None:
            every = self.INDEX_EVERY
            step = every * max(self._READ_BLOCK // every, 1)
            self._index = np.concatenate(
                [self._read(a, min(step, self.size - a))[::every] for a in range(0, self.size, step)]
                or [np.empty(0)])
        return self._index

    def _read(self, offset: int, count: int) -> np.ndarray:
        values = _stretch(self.path, _DTYPES[pl.Float64], offset, count)
        if self.decimals is not None:
            values = pl.Series(values).round(self.decimals).to_numpy()
        return values


class FrameStore:
    """Writes a :class:`StoredFrame` into ``folder`` (made if need be), a column at a time;
    every column has the first one's length. The folder is the store's alone: a column written
    twice is refused."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._dtypes: dict[str, pl.DataType] = {}
        self._height: int | None = None

    def add(self, name: str, values: np.ndarray) -> None:
        """Write the column ``name`` (floats as Float64, NaN for a missing value; booleans as
        Boolean)."""
        dtype = pl.Boolean if values.dtype == np.bool_ else pl.Float64
        values = np.ascontiguousarray(values, dtype=_DTYPES[dtype])
        if self._height is not None and values.shape != (self._height,):
            raise ValueError(f"column {name} has {values.shape} rows, the others {self._height}")
        if name in self._dtypes:
            raise ValueError(f"column {name} is already stored")
        values.tofile(self.folder / f"{name}.bin")
        self._dtypes[name] = dtype
        self._height = values.shape[0]

    def frame(self) -> StoredFrame:
        """The frame of the columns added."""
        return StoredFrame(self.folder, tuple(self._dtypes.items()), self._height or 0)


def column_array(frame: pl.DataFrame | StoredFrame, name: str) -> np.ndarray:
    """The column ``name`` of either kind of frame as an array (a float column's nulls NaN), a
    stored one's read without the copy a Series would make."""
    return frame.array(name) if isinstance(frame, StoredFrame) else frame[name].to_numpy()


def time_column(frame: pl.DataFrame | StoredFrame, name: str) -> np.ndarray | StoredColumn:
    """A sorted float column of either kind of frame (its times): an array, or a stored
    frame's column left in its file (:meth:`StoredFrame.sorted_column`)."""
    return frame.sorted_column(name) if isinstance(frame, StoredFrame) else frame[name].to_numpy()


class FrameColumns:
    """Where a raster's columns go, one after another: a frame in memory, or a
    :class:`FrameStore` in ``store`` when it is given."""

    def __init__(self, store: str | Path | None):
        self._store = None if store is None else FrameStore(store)
        self._series: list[pl.Series] = []

    def add(self, name: str, values: np.ndarray) -> None:
        """The column ``name`` (floats: NaN for a missing value, null in the frame)."""
        if self._store is None:
            self._series.append(pl.Series(name, values, nan_to_null=values.dtype != np.bool_))
        else:
            self._store.add(name, values)

    def frame(self) -> pl.DataFrame | StoredFrame:
        """The frame of the columns added."""
        return pl.DataFrame(self._series) if self._store is None else self._store.frame()
