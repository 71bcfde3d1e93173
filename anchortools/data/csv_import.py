"""Measured data: CSV recordings of a real plant turned into the files of a data-set directory.

A data set (:mod:`anchortools.data.dataset_files`) is ``D2_dataset.h5`` (equilibria),
``D1_train.h5`` and ``D1_test.h5`` (trajectories). :func:`import_csv` writes one of them per
call from one or more CSV files, so a directory assembled by three calls loads with
:func:`~anchortools.data.dataset_files.load_dataset`::

    anchortools data import --csv steps.csv --time t --inputs pwm --states theta \\
        --static --hold 2 --out tail/
    anchortools data import --csv run1.csv run2.csv --time t --inputs pwm --states theta \\
        --split train --dt 0.03 --window 6 --label switching_hz=0.5 --out tail/
    anchortools data import --csv run3.csv --time t --inputs pwm --states theta \\
        --split test --window 6 --label switching_hz=2 --out tail/

or, from Python, ``import_csv(["run1.csv"], "tail", target="train", time="t",
inputs=["pwm"], states=["theta"], dt=0.03, window=6.0)``.

Reading
-------
* Comma-separated text (UTF-8, an optional byte-order mark), read with the stdlib :mod:`csv`
  module; nothing in a file is evaluated. Only regular files are read: a missing file, a
  directory, a pipe or a device (``/dev/zero``) is a one-line ``OSError`` naming it.
* Memory: a file is read once, in blocks, and its rows are parsed into float64 blocks, so
  reading takes about twice the used columns' arrays (8 bytes per number of every row) plus
  about a megabyte, whatever the size of the file or the number of its unused columns; a line
  may have at most :data:`MAX_LINE_CHARS` characters. (``benchmarks/bench_import.py`` gives
  the peak of a whole import of a 1 GB file.)
* The first non-blank row is the header; only the named columns are
  read (others, e.g. DeepLabCut likelihoods, are ignored), and every file must hold all of
  them (else a one-line ``ValueError`` names the file, the missing columns and the available
  ones).
* A DeepLabCut file is read as it is: when the header's first cell is ``scorer`` (any case),
  the next non-blank rows must be ``bodyparts`` and ``coords`` (or ``individuals``,
  ``bodyparts``, ``coords``), and the columns are named by joining these rows with ``_``:
  ``tip_x``, ``tip_likelihood`` (``mouse1_tip_x``); the first column, the frame index, is
  ``frame`` (:data:`DLC_INDEX`). Other rows after ``scorer`` are an error asking to flatten
  the header.
* A cell is a plain decimal number (sign, digits, an optional point and exponent:
  ``-0.5``, ``1e-3``); an empty cell, ``nan`` (any case) or a missing trailing cell is NaN.
  Anything else (text, infinity, ``1_000``) is an error naming file, line and column, and so
  is a row with more cells than the header.
* The time column (seconds) must strictly increase over the rows where it is given (else an
  error names file and line). A file without data rows is an error.
* Rows with a NaN in any used column are dropped and counted (``rows_with_nan``).

Trajectories (``target="train"`` or ``"test"``, a D1 file)
-----------------------------------------------------------
* A recording is split where consecutive valid rows are more than ``max_gap`` seconds apart
  (default: :data:`GAP_INTERVALS` times the file's median sample interval); nothing is
  interpolated across such a gap. Each piece is resampled to ``t0 + k dt`` (``t0`` its first
  valid time, ``k = 0, 1, ...`` up to its last valid time): states by linear interpolation,
  inputs by zero-order hold (the last sample at or before each instant: PWM commands are
  piecewise constant and must not be smeared). A dropped NaN row shorter than a gap is
  interpolated (states) or held (inputs) across. The grid also takes the instant ``t0 + k dt``
  that falls at most ``dt / 2`` after the last valid time (timestamp jitter must not cost a
  window its last sample); the states are held there, not extrapolated, because a slope through
  the last two jittered samples is noisier than the at most half-sample offset of holding.
* ``dt`` defaults to the sample period of a D1 file already in the directory (the file
  appended to, or the other split: train and test must share ``dt``), else to the median
  sample interval of the first file (rounded to 9 significant digits), provided every
  file's intervals (gaps excepted) lie within :data:`REGULAR_TOLERANCE` of it; irregular
  recordings need ``dt``. ``dt`` may be at most :data:`MAX_UPSAMPLING` (10) times finer than
  each file's median sample interval (upsampling invents data), and a resampled piece may have
  at most :data:`MAX_PIECE_SAMPLES` (10 million) samples, so that neither resampling nor one
  long piece can exhaust memory. What is read is kept: peak memory grows with the output (the
  used columns as float64; ``benchmarks/bench_import.py`` measures 5.4-6.2x the output at
  50-300 MB of CSV), not with the file's unused columns, so a file whose used columns hold
  more than about a sixth of the machine's memory cannot be imported in one go.
* A window of ``window`` seconds is ``window / dt`` samples (a whole number). Each piece is cut
  into consecutive non-overlapping windows from its start; shorter pieces and the leftover
  end of each piece are dropped and counted. Without ``window`` (and not appending) each piece
  gives one trajectory, all truncated to the shortest piece's length (``samples_truncated``).
  Appending, the window defaults to the length of the trajectories in the file.
* Each stored trajectory gets one dict of the ``waveforms`` attribute,
  ``{"source": file name, "t_start": time of its first sample (s), **labels}``; a label's
  value is a float when it is a plain decimal number, else the string. A label with an empty
  value, a key given twice, and a value that reads as a number but is not a finite plain
  decimal (``nan``, ``inf``, ``1e999``, ``1_000``) are errors; whether a value is sensible
  (a positive switching frequency) is for the study to check.

Equilibria (``target="static"``, the D2 file)
---------------------------------------------
* Default: every valid row is one (u, x) equilibrium pair; the time column is optional
  (when given, it is checked to increase).
* ``hold=S``: each file is split into segments of constant input (exact equality of all input
  columns over consecutive valid rows). A segment whose rows span at least ``S`` seconds gives
  one equilibrium: its input, and the mean of the states over its rows in the last ``S``
  seconds. Shorter segments are dropped and counted.

Writing
-------
Files are written only by :mod:`fmu_models.dataset_writers` (atomic, checksummed, no pickle; a
full disk is a one-line :class:`fmu_models.files.DiskFullError`, passed on). Attributes:
``layout`` (``StateLayout.flat`` with the state names), ``counts`` (``n_total`` and one dict
per import: rows read, NaN rows dropped, pieces, windows kept and what was dropped),
``plant`` (``{"name": "imported", "class": "CSV recording", "files": [{"name", "sha256"}],
"time", "inputs", "states", "n_x", "n_u"}``), ``parameters`` (``{"imports": [settings of each import]}``), ``versions``
and, for D1, ``waveforms``. No ``generation`` attribute: the three files come from separate
commands. An existing target file is an error unless ``append`` is set, which adds to it (same
channels, ``dt`` and trajectory length, else an error; without a file it writes a new one). Channel names must also agree with
the other imported files in the directory. ``out`` must be a folder or not exist.

An import is a job of :mod:`anchortools.data.jobs` (lock, parts, resumption): each CSV file read
is a part in ``out/.parts-import-<target>``, so a killed import reads only the files it had not
read yet when rerun; the file written carries the import's hash (attribute ``job``), so a rerun
of an import that completed (the same files, unchanged, and settings) writes nothing. A bad
file (a one-line error) removes the parts, and ``out`` if the import created it.

Messages name a setting by its Python name with the command-line option after it:
``dt (--dt)``, ``append (--append)``.
"""

from __future__ import annotations

import codecs
import csv
import dataclasses
import functools
import hashlib
import itertools
import json
import math
import os
import re
import shutil
import stat
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fmu_models.layout import StateLayout

from anchortools.data.dataset_files import (
    FILE_D2,
    FILE_TEST,
    FILE_TRAIN,
    Counts,
    read_equilibria_file,
    read_job_attrs,
    read_trajectories_file,
    write_equilibria,
    write_trajectories,
)
from anchortools.data.jobs import DataJob, Task, run_job
from anchortools.versions import package_versions

__all__ = [
    "DLC_INDEX",
    "GAP_INTERVALS",
    "MAX_LINE_CHARS",
    "MAX_PIECE_SAMPLES",
    "MAX_UPSAMPLING",
    "REGULAR_TOLERANCE",
    "TARGETS",
    "ImportResult",
    "Recording",
    "import_csv",
    "parse_labels",
    "read_recording",
    "resample",
]

#: File written for each target.
TARGETS = {"static": FILE_D2, "train": FILE_TRAIN, "test": FILE_TEST}
#: Default ``max_gap``, in median sample intervals of the file.
GAP_INTERVALS = 5
#: Largest relative spread of the sample intervals for which ``dt`` may be left to default.
REGULAR_TOLERANCE = 0.01
#: ``dt`` may be at most this many times finer than a file's median sample interval.
MAX_UPSAMPLING = 10
#: Most samples one resampled piece may have (a bound on the memory an import can take).
MAX_PIECE_SAMPLES = 10_000_000
#: Value of the ``plant`` attribute's ``name`` in imported files.
PLANT_NAME = "imported"
_RESERVED_LABELS = ("source", "t_start")
#: A plain decimal number: sign, digits with an optional point, optional exponent (ASCII only).
_PLAIN_NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
#: Name given to the first column (the frame index) of a DeepLabCut file.
DLC_INDEX = "frame"
#: The header rows of a DeepLabCut file after ``scorer`` (``individuals`` only in multi-animal files).
_DLC_LEVELS = ["individuals", "bodyparts", "coords"]
#: Longest line of a CSV file (characters).
MAX_LINE_CHARS = 16 * 2**20
#: Bytes read from a CSV file at a time.
_READ_BYTES = 2**18
#: Rows parsed into one float64 block.
_BLOCK_ROWS = 4096
_LINE_BREAK = re.compile(r"\r\n|\r|\n")


@dataclass(frozen=True, eq=False)
class Recording:
    """The used columns of one CSV file, rows with a NaN dropped.

    Parameters
    ----------
    path : Path
        The file read.
    sha256 : str
        Hex digest of its bytes.
    t : array (N,) or None
        Times of the valid rows (s); None without a time column.
    u : array (N, n_u)
        Inputs of the valid rows.
    x : array (N, n_x)
        States of the valid rows.
    intervals : array (M,)
        Differences of consecutive given times (s), before dropping NaN rows.
    n_rows : int
        Data rows read.
    n_nan_rows : int
        Rows dropped for a NaN in a used column.
    """

    path: Path
    sha256: str
    t: np.ndarray | None
    u: np.ndarray
    x: np.ndarray
    intervals: np.ndarray
    n_rows: int
    n_nan_rows: int

    @property
    def name(self) -> str:
        return self.path.name


@dataclass(frozen=True)
class ImportResult:
    """What one :func:`import_csv` call wrote.

    Parameters
    ----------
    path : Path
        The file written.
    target : {"static", "train", "test"}
    n_added : int
        Equilibria or trajectories added by this call.
    n_total : int
        Equilibria or trajectories now in the file.
    counts : dict
        This import's counts, as stored in the file's ``counts`` attribute.
    dt : float or None
        Sample period of the trajectories (s); None for equilibria.
    n_steps : int or None
        Samples per trajectory, T; None for equilibria.
    """

    path: Path
    target: str
    n_added: int
    n_total: int
    counts: dict
    dt: float | None = None
    n_steps: int | None = None

    def summary(self) -> str:
        """One line: what was written and what was dropped."""
        c = self.counts
        read = f"{c['files']} file(s), {c['rows_read']} rows, {c['rows_with_nan']} with NaN dropped"
        if self.target == "static":
            what = f"+{self.n_added} equilibria ({self.n_total} in the file)"
            if "segments" in c:
                read += f", {c['segments']} constant-input segments, {c['segments_too_short']} shorter than the hold"
        else:
            what = f"+{self.n_added} trajectories of T = {self.n_steps} at dt = {self.dt:g} s ({self.n_total} in the file)"
            read += (f", {c['pieces']} pieces ({c['gaps_split']} gap splits), {c['pieces_too_short']} too short, "
                     f"{c['leftover_samples_dropped']} leftover samples dropped")
            if c.get("samples_truncated"):
                read += f", {c['samples_truncated']} samples truncated to the shortest piece"
        return f"{self.path}: {what} from {read}"


# ---------------------------------------------------------------------------- reading
def _plain_float(text: str) -> float | None:
    """``float(text)`` if ``text`` is a plain decimal number (possibly overflowing to inf), else None."""
    return float(text) if _PLAIN_NUMBER.fullmatch(text) else None


def _reads_as_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _number(cell: str, path: Path, line: int, column: str) -> float:
    cell = cell.strip()
    if not cell or cell.lower() == "nan":
        return math.nan
    value = _plain_float(cell)
    where = f"{path}: line {line}, column {column!r}: {cell!r}"
    if value is None:
        if _reads_as_float(cell) and math.isinf(float(cell)):
            raise ValueError(f"{where} is not a finite number")
        raise ValueError(f"{where} is not a number (plain decimal or scientific notation, e.g. -0.5 or 1e-3)")
    if math.isinf(value):
        raise ValueError(f"{where} is not a finite number")
    return value


def _next_row(reader):
    """The next row of ``reader`` holding a non-blank cell, or None at the end."""
    return next((row for row in reader if any(cell.strip() for cell in row)), None)


def _dlc_header(path: Path, reader, scorer: list[str]) -> list[str]:
    """The column names of a DeepLabCut file: its header rows after ``scorer`` joined by ``_``."""

    def refuse(reason):
        return ValueError(f"{path}: line {reader.line_num}: this looks like a DeepLabCut file with a 3-row header "
                          f"(scorer/bodyparts/coords), but {reason}; flatten it to one header row (e.g. tip_x, "
                          "tip_y) first")

    levels = []
    while True:
        row = _next_row(reader)
        if row is None:
            raise refuse("the file ends before the 'coords' row")
        row = [cell.strip() for cell in row]
        names = [level[0].lower() for level in levels] + [row[0].lower()]
        if names not in (_DLC_LEVELS[1:1 + len(names)], _DLC_LEVELS[:len(names)]):
            raise refuse(f"this row starts with {row[0]!r}")
        if len(row) != len(scorer):
            raise refuse(f"its {row[0]!r} row has {len(row)} cells, the 'scorer' row {len(scorer)}")
        if not all(row[1:]):
            raise refuse(f"its {row[0]!r} row has an empty cell")
        levels.append(row)
        if names[-1] == "coords":
            break
    return [DLC_INDEX] + ["_".join(level[j] for level in levels) for j in range(1, len(scorer))]


def _file_kind(mode: int) -> str | None:
    """What a file that is not a regular file is (None for a regular file)."""
    kinds = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a pipe (FIFO)"), (stat.S_ISCHR, "a character device"),
             (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))
    if stat.S_ISREG(mode):
        return None
    return next((kind for test, kind in kinds if test(mode)), "not a regular file")


def _refuse_kind(path: Path, mode: int) -> None:
    kind = _file_kind(mode)
    if kind == "a directory":
        raise IsADirectoryError(f"{path}: is a directory, not a CSV file")
    if kind is not None:
        raise OSError(f"{path}: is {kind}, not a regular file; CSV files are read from regular files only")


def _unreadable(path: Path, exc: OSError) -> OSError:
    if isinstance(exc, FileNotFoundError):
        return FileNotFoundError(f"{path}: file not found")
    return OSError(f"{path}: cannot read the file ({exc.strerror or exc})")


def _open_regular(path: Path):
    """``path`` opened for binary reading, refused (one line) unless it is a regular file.

    The path is checked before it is opened (opening a pipe would wait for a writer), and the
    opened file again (the path may have been replaced in between)."""
    try:
        mode = os.stat(path).st_mode
    except OSError as exc:
        raise _unreadable(path, exc) from None
    _refuse_kind(path, mode)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        raise _unreadable(path, exc) from None
    try:
        _refuse_kind(path, os.fstat(fd).st_mode)
    except OSError:
        os.close(fd)
        raise
    return os.fdopen(fd, "rb")


def _text_lines(fh, path: Path, digest):
    """The lines of UTF-8 file ``fh`` (binary), each with its line break, read in blocks of
    :data:`_READ_BYTES`; a leading byte-order mark is skipped and ``digest`` takes every byte.

    Lines end at ``\n``, ``\r\n`` or ``\r`` (as :mod:`csv` expects, like ``open(newline="")``); a
    line longer than :data:`MAX_LINE_CHARS` is an error, so a file without line breaks cannot
    fill memory."""
    decoder = codecs.getincrementaldecoder("utf-8")()
    done, rest, first = 0, "", True  # bytes of the file before this block; the unfinished last line
    block = fh.read(_READ_BYTES)
    digest.update(block)
    while True:
        final = not block
        pending = len(decoder.getstate()[0])  # bytes of a character begun in the last block
        try:
            text = decoder.decode(block, final)
        except UnicodeDecodeError as exc:
            raise ValueError(f"{path}: not UTF-8 text ({exc.reason} at byte {done - pending + exc.start})") from None
        if first and text:
            text, first = text.removeprefix("\ufeff"), False
        text = rest + text
        start = 0
        for m in _LINE_BREAK.finditer(text):
            if m.end() == len(text) and m.group() == "\r" and not final:
                break  # "\r\n" may continue in the next block
            yield text[start:m.end()]
            start = m.end()
        rest = text[start:]
        if len(rest) > MAX_LINE_CHARS:
            raise ValueError(f"{path}: a line is longer than {MAX_LINE_CHARS} characters (not a CSV recording?)")
        if final:
            if rest:
                yield rest
            return
        done += len(block)
        block = fh.read(_READ_BYTES)
        digest.update(block)


class _Columns:
    """The used columns of the data rows, parsed into float64 blocks of :data:`_BLOCK_ROWS` rows
    (so the Python objects alive at once are bounded whatever the file's length)."""

    def __init__(self, n_cols: int):
        self.n_cols, self.blocks, self.rows = n_cols, [], []

    def append(self, values: list) -> None:
        self.rows.append(values)
        if len(self.rows) == _BLOCK_ROWS:
            self.blocks.append(np.array(self.rows, dtype=float).reshape(-1, self.n_cols))
            self.rows = []

    def finish(self) -> list:
        if self.rows:
            self.blocks.append(np.array(self.rows, dtype=float).reshape(-1, self.n_cols))
            self.rows = []
        return self.blocks


def _without_nan(blocks: list, n_cols: int) -> np.ndarray:
    """The rows of ``blocks`` without a NaN, in one (N, n_cols) array; the blocks are consumed
    (freed as they are copied, so the peak is about one copy of the data)."""
    n_ok = sum(int(np.isfinite(b).all(axis=1).sum()) for b in blocks)
    out = np.empty((n_ok, n_cols))
    at = 0
    blocks.reverse()
    while blocks:
        b = blocks.pop()
        ok = b[np.isfinite(b).all(axis=1)]
        out[at:at + len(ok)] = ok
        at += len(ok)
    return out


def read_recording(path, time: str | None, inputs, states, *, like: Recording | None = None) -> Recording:
    """Read the used columns of one CSV file and drop the rows holding a NaN.

    The file is read once, in blocks, and its rows parsed into float64 blocks: the memory taken
    is about twice the returned arrays (the used columns of every row, 8 bytes a number) plus a
    constant (about :data:`_READ_BYTES` and :data:`_BLOCK_ROWS` rows), whatever the size of the
    file or the number of its unused columns.

    Parameters
    ----------
    path : path-like
        CSV file with a header row; a regular file (not a directory, pipe or device).
    time : str or None
        Name of the time column (s), or None.
    inputs, states : sequence of str
        Names of the input and state columns.
    like : Recording, optional
        The first file of the import; named in the error when this file lacks a column.

    Returns
    -------
    Recording

    Raises
    ------
    ValueError
        Not UTF-8 text, a line longer than :data:`MAX_LINE_CHARS`, no header or no data rows,
        a missing column, a row longer than the header, a cell that is not a plain number, time
        not strictly increasing, or no row without NaN.
    OSError
        The file cannot be read or is not a regular file, with a one-line message naming it:
        :class:`FileNotFoundError`, :class:`IsADirectoryError`, :class:`OSError` for a pipe,
        device or socket.
    """
    path = Path(path)
    digest = hashlib.sha256()
    wanted = ([time] if time is not None else []) + list(inputs) + list(states)
    columns = _Columns(len(wanted))
    with _open_regular(path) as fh:
        reader = csv.reader(_text_lines(fh, path, digest))
        try:
            header = _next_row(reader)
            if header is None:
                raise ValueError(f"{path}: empty file (a header row naming the columns is required)")
            header = [cell.strip() for cell in header]
            dlc = header[0].lower() == "scorer"
            if dlc:
                header = _dlc_header(path, reader, header)
            missing = [c for c in wanted if c not in header]
            if missing:
                other = f" (which {like.name} has)" if like is not None else ""
                joined = " (joined from its DeepLabCut header rows as <bodypart>_<coord>)" if dlc else ""
                raise ValueError(f"{path}: no column {', '.join(repr(c) for c in missing)}{other}; "
                                 f"the file has {', '.join(repr(c) for c in header)}{joined}")
            doubled = [c for c in wanted if header.count(c) > 1]
            if doubled:
                raise ValueError(f"{path}: column {doubled[0]!r} appears {header.count(doubled[0])} times in the header")
            index = [header.index(c) for c in wanted]
            last_t = last_line = None  # the last given time and its line
            for row in reader:
                if not row:
                    continue  # a blank line
                if len(row) > len(header):
                    raise ValueError(f"{path}: line {reader.line_num}: {len(row)} fields, more than the "
                                     f"{len(header)} of the header")
                values = [_number(row[j] if j < len(row) else "", path, reader.line_num, c)
                          for j, c in zip(index, wanted)]
                if time is not None and not math.isnan(values[0]):
                    if last_t is not None and values[0] <= last_t:
                        raise ValueError(f"{path}: time {time!r} does not increase at line {reader.line_num} "
                                         f"({values[0]:.9g} s after {last_t:.9g} s at line {last_line})")
                    last_t, last_line = values[0], reader.line_num
                columns.append(values)
        except csv.Error as exc:
            raise ValueError(f"{path}: line {reader.line_num}: not valid CSV ({exc})") from None
    blocks = columns.finish()
    n_rows = sum(len(b) for b in blocks)
    if not n_rows:
        raise ValueError(f"{path}: no data rows after the header")
    intervals = np.empty(0)
    if time is not None:
        intervals = np.diff(np.concatenate([b[~np.isnan(b[:, 0]), 0] for b in blocks]))
    data = _without_nan(blocks, len(wanted))
    if not len(data):
        raise ValueError(f"{path}: every one of the {n_rows} rows has a NaN in a used column")
    n_t = 1 if time is not None else 0
    n_u = len(inputs)
    return Recording(path, digest.hexdigest(), data[:, 0] if n_t else None,
                     data[:, n_t:n_t + n_u], data[:, n_t + n_u:], intervals, n_rows, n_rows - len(data))


def parse_labels(items) -> dict:
    """``["KEY=VALUE", ...]`` as a dict; a value is a float when it is a plain decimal number.

    Parameters
    ----------
    items : sequence of str

    Returns
    -------
    dict of str to float or str

    Raises
    ------
    ValueError
        Not ``KEY=VALUE``, an empty value, a reserved or repeated key, or a value that reads
        as a number but not as a finite plain decimal one (``nan``, ``inf``, ``1e999``, ``1_000``).
    """
    out = {}
    for item in items or ():
        key, sep, value = str(item).partition("=")
        key, value = key.strip(), value.strip()
        if not sep or not key:
            raise ValueError(f"label {item!r} is not KEY=VALUE")
        if not value:
            raise ValueError(f"label {item!r} has an empty value")
        if key in _RESERVED_LABELS:
            raise ValueError(f"label key {key!r} is reserved (every trajectory records its {', '.join(_RESERVED_LABELS)})")
        if key in out:
            raise ValueError(f"label key {key!r} is given twice")
        number = _plain_float(value)
        if number is None and _reads_as_float(value):
            number = float(value)
            if math.isfinite(number):
                raise ValueError(f"label {item!r}: {value!r} is not a plain decimal number (e.g. 1000 or 1e3)")
        if number is not None and not math.isfinite(number):
            raise ValueError(f"label {item!r}: {value!r} is not a finite number")
        out[key] = value if number is None else number
    return out


# ---------------------------------------------------------------------------- resampling
def _grid_size(t0: float, t1: float, dt: float) -> float:
    """Samples of the grid ``t0 + k dt`` up to ``t1 + dt / 2`` (a float: it may be huge or inf)."""
    span = float(t1 - t0) / float(dt)  # Python floats: inf, not a numpy overflow warning
    return math.floor(span + 0.5) + 1.0 if span < 2 * MAX_PIECE_SAMPLES else math.inf


def resample(t, u, x, dt: float):
    """Resample one gap-free piece to the grid ``t[0] + k dt`` up to ``t[-1] + dt / 2``.

    A grid instant after ``t[-1]`` (by at most half a sample) holds the last sample.

    Parameters
    ----------
    t : array (N,)
        Strictly increasing times (s).
    u : array (N, n_u)
        Inputs: zero-order hold (the last sample at or before each grid instant).
    x : array (N, n_x)
        States: linear interpolation.
    dt : float
        Sample period (s).

    Returns
    -------
    tk : array (K,)
    uk : array (K, n_u)
    xk : array (K, n_x)

    Raises
    ------
    ValueError
        More than :data:`MAX_PIECE_SAMPLES` samples.
    """
    t, u, x = np.asarray(t, float), np.asarray(u, float), np.asarray(x, float)
    k = _grid_size(t[0], t[-1], dt)
    if k > MAX_PIECE_SAMPLES:
        raise ValueError(f"{t[-1] - t[0]:.9g} s at dt = {dt:g} s is {k:.3g} samples, more than the limit of "
                         f"{MAX_PIECE_SAMPLES} per piece")
    tk = t[0] + dt * np.arange(int(k))
    xk = np.column_stack([np.interp(tk, t, x[:, j]) for j in range(x.shape[1])])  # held after t[-1]
    # a grid instant a rounding error before a sample takes that sample's value
    held = np.searchsorted(t, tk + 1e-9 * dt, side="right") - 1
    return tk, u[held], xk


def _median_interval(rec: Recording) -> float | None:
    return float(np.median(rec.intervals)) if rec.intervals.size else None


def _default_dt(recordings, max_gap) -> float:
    first = _median_interval(recordings[0])
    if first is None:
        raise ValueError(f"{recordings[0].path}: fewer than two times, so no sample interval to take dt from; give dt (--dt)")
    for rec in recordings:
        med = _median_interval(rec) or first
        gap = max_gap if max_gap is not None else GAP_INTERVALS * med
        steps = rec.intervals[rec.intervals <= gap]
        if steps.size and np.max(np.abs(steps - first)) > REGULAR_TOLERANCE * first:
            raise ValueError(
                f"{rec.path}: sample intervals range from {steps.min():.6g} to {steps.max():.6g} s, more than "
                f"{REGULAR_TOLERANCE:.0%} from the first file's median {first:.6g} s; give dt (--dt) to resample to"
            )
    # 9 significant digits: the float noise of decimal time stamps (0.010000000000000009) goes
    return float(f"{first:.9g}")


# ---------------------------------------------------------------------------- the two kinds of file
def _check_dt(recordings, dt) -> None:
    """Refuse a ``dt`` more than :data:`MAX_UPSAMPLING` times finer than a file's median interval."""
    for rec in recordings:
        med = _median_interval(rec)
        if med is not None and dt * MAX_UPSAMPLING < med * (1 - 1e-9):
            raise ValueError(f"{rec.path}: dt = {dt:g} s is more than {MAX_UPSAMPLING} times finer than the file's "
                             f"median sample interval {med:.6g} s (upsampling invents data); give dt (--dt) of at "
                             f"least {med / MAX_UPSAMPLING:.6g} s")


def _trajectories(recordings, dt, window_steps, max_gap, labels):
    """Windows of the resampled pieces: x (n, T, n_x), u (n, T, n_u), waveforms, counts."""
    _check_dt(recordings, dt)
    pieces, per_file = [], []
    n_gaps = n_tiny = 0
    for i, rec in enumerate(recordings):
        gap = max_gap if max_gap is not None else GAP_INTERVALS * (_median_interval(rec) or dt)
        cuts = np.flatnonzero(np.diff(rec.t) > gap) + 1
        n_gaps += cuts.size
        mine = 0
        for idx in np.split(np.arange(rec.t.size), cuts):
            if idx.size < 2:
                n_tiny += 1
                continue
            t0, t1 = rec.t[idx[0]], rec.t[idx[-1]]
            k = _grid_size(t0, t1, dt)
            if k > MAX_PIECE_SAMPLES:
                raise ValueError(f"{rec.path}: the piece from {t0:.9g} s to {t1:.9g} s is {k:.3g} samples at dt = "
                                 f"{dt:g} s, more than the limit of {MAX_PIECE_SAMPLES} per piece; split the file "
                                 "or give a coarser dt (--dt)")
            pieces.append((i, *resample(rec.t[idx], rec.u[idx], rec.x[idx], dt)))
            mine += 1
        per_file.append({"name": rec.name, "rows_read": rec.n_rows, "rows_with_nan": rec.n_nan_rows, "pieces": mine,
                         "windows": 0})
    if not pieces:
        raise ValueError("no piece of the recordings holds two valid samples (gaps longer than max_gap everywhere?)")
    truncate = window_steps is None
    steps = min(len(p[1]) for p in pieces) if truncate else window_steps
    if steps < 2:
        raise ValueError(f"the shortest piece has {steps} sample at dt = {dt:g} s; give a window (--window) "
                         "of at least two samples")
    xs, us, waveforms = [], [], []
    n_short = leftover = truncated = 0
    for i, tk, uk, xk in pieces:
        n_win = 1 if truncate else len(tk) // steps
        if n_win == 0:
            n_short += 1
            continue
        for w in range(n_win):
            sl = slice(w * steps, (w + 1) * steps)
            xs.append(xk[sl])
            us.append(uk[sl])
            waveforms.append({"source": recordings[i].name, "t_start": float(tk[sl.start]), **labels})
        rest = len(tk) - n_win * steps
        truncated += rest if truncate else 0
        leftover += 0 if truncate else rest
        per_file[i]["windows"] += n_win
    if not xs:
        longest = max(len(p[1]) for p in pieces)
        raise ValueError(f"no window of {steps} samples ({steps * dt:g} s) fits in any piece; the longest has "
                         f"{longest} samples at dt = {dt:g} s")
    counts = {
        "files": len(recordings),
        "rows_read": sum(r.n_rows for r in recordings),
        "rows_with_nan": sum(r.n_nan_rows for r in recordings),
        "gaps_split": n_gaps,
        "pieces": len(pieces) + n_tiny,
        "pieces_too_short": n_short + n_tiny,
        "windows_kept": len(xs),
        "leftover_samples_dropped": leftover,
        "samples_truncated": truncated,
        "window": "shortest piece (every piece truncated to it)" if truncate else f"{steps * dt:g} s",
        "n_steps": steps,
        "dt": dt,
        "per_file": per_file,
    }
    return np.stack(xs), np.stack(us), waveforms, counts


def _equilibria(recordings, hold):
    """(u (N, n_u), x (N, n_x), counts) from every valid row, or from each held input."""
    counts = {"files": len(recordings), "rows_read": sum(r.n_rows for r in recordings),
              "rows_with_nan": sum(r.n_nan_rows for r in recordings)}
    if hold is None:
        return np.concatenate([r.u for r in recordings]), np.concatenate([r.x for r in recordings]), counts
    us, xs = [], []
    n_segments = n_short = 0
    for rec in recordings:
        starts = np.concatenate([[0], np.flatnonzero(np.any(rec.u[1:] != rec.u[:-1], axis=1)) + 1, [len(rec.u)]])
        for a, b in itertools.pairwise(starts):
            n_segments += 1
            t = rec.t[a:b]
            slack = 1e-9 * max(hold, 1.0)
            if t[-1] - t[0] < hold - slack:
                n_short += 1
                continue
            last = t >= t[-1] - hold - slack
            us.append(rec.u[a])
            xs.append(rec.x[a:b][last].mean(axis=0))
    counts.update(segments=n_segments, segments_too_short=n_short, hold=hold)
    if not us:
        raise ValueError(f"no constant-input segment lasts the hold of {hold:g} s ({n_segments} segments)")
    return np.array(us), np.array(xs), counts


# ---------------------------------------------------------------------------- files in the directory
def _stored_files(out: Path) -> dict:
    """``{target: (x, u, dt, attrs)}`` of the data-set files already in ``out`` (dt None for D2)."""
    found = {}
    for target, name in TARGETS.items():
        path = out / name
        if not path.is_file():
            continue
        if target == "static":
            u, x, info = read_equilibria_file(path)
            found[target] = (x, u, None, info["attrs"])
        else:
            x, u, dt, info = read_trajectories_file(path)
            found[target] = (x, u, dt, info["attrs"])
    return found


def _check_channels(path: Path, attrs: dict, inputs, states) -> None:
    plant = attrs.get("plant")
    if not isinstance(plant, dict) or plant.get("name") != PLANT_NAME:
        raise ValueError(f"{path}: not a file written by `anchortools data import`; use another directory")
    if (plant.get("inputs"), plant.get("states")) != (inputs, states):
        raise ValueError(f"{path} holds inputs {plant.get('inputs')} and states {plant.get('states')}, this import "
                         f"inputs {inputs} and states {states}: the files of a data set need the same channels")


def _trajectory_dt(out: Path, target: str, stored: dict, dt, recordings, max_gap) -> float:
    """The sample period: that of the D1 file appended to or of the other split, else ``dt``, else
    the first file's median interval."""
    other = {"train": "test", "test": "train"}[target]
    fixed = next(((out / TARGETS[k], stored[k][2]) for k in (target, other) if k in stored), None)
    if fixed is None:
        return dt if dt is not None else _default_dt(recordings, max_gap)
    if dt is not None and not math.isclose(dt, fixed[1], rel_tol=1e-9):
        raise ValueError(f"{fixed[0]} has dt = {fixed[1]:g} s, this import dt = {dt:g} s: the trajectories of a "
                         "data set share dt")
    return fixed[1]


def _check_settings(target, inputs, states, time, dt, window, hold, max_gap, labels) -> None:
    if target not in TARGETS:
        raise ValueError(f"target must be one of {', '.join(TARGETS)}, got {target!r}")
    if not inputs or not states:
        raise ValueError("need at least one input and one state column")
    used = ([time] if time is not None else []) + inputs + states
    if len(set(used)) != len(used):
        raise ValueError(f"a column is named twice among time, inputs and states: {used}")
    static = target == "static"
    given = ({"dt (--dt)": dt, "window (--window)": window, "max_gap (--max-gap)": max_gap,
              "labels (--label)": labels or None} if static else {"hold (--hold)": hold})
    unused = [k for k, v in given.items() if v is not None]
    if unused:
        raise ValueError(f"{', '.join(unused)} not used for " + ("equilibria (--static)" if static else
                                                                 "trajectories (--split)"))
    for name, value in (("dt (--dt)", dt), ("window (--window)", window), ("hold (--hold)", hold),
                        ("max_gap (--max-gap)", max_gap)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
    if time is None and (not static or hold is not None):
        raise ValueError("a time column (--time) is needed for " + ("the hold" if static else "trajectories"))


# ---------------------------------------------------------------------------- the import
def import_csv(files, out, *, target: str, inputs, states, time: str | None = None, dt: float | None = None,
               window: float | None = None, hold: float | None = None, max_gap: float | None = None,
               labels=None, append: bool = False) -> ImportResult:
    """Write one data-set file of directory ``out`` from CSV recordings (see the module docstring).

    Parameters
    ----------
    files : sequence of path-like
        CSV files, each with a header row holding every named column.
    out : path-like
        Data-set directory (created if needed).
    target : {"static", "train", "test"}
        Write ``D2_dataset.h5`` (equilibria), ``D1_train.h5`` or ``D1_test.h5`` (trajectories).
    inputs, states : sequence of str
        Input and state column names (at least one each, all distinct).
    time : str, optional
        Time column (s); required for trajectories and for ``hold``.
    dt : float, optional
        Sample period of the trajectories (s); default as described in the module docstring.
    window : float, optional
        Trajectory length (s), a whole number of ``dt``; default: the shortest piece (or, when
        appending, the file's trajectory length).
    hold : float, optional
        Equilibria only: the length of the end of each constant-input segment averaged (s).
    max_gap : float, optional
        Trajectories only: longest interval between valid rows interpolated across (s);
        default :data:`GAP_INTERVALS` median sample intervals of each file.
    labels : dict or sequence of "KEY=VALUE", optional
        Trajectories only: added to each trajectory's ``waveforms`` dict.
    append : bool, default=False
        Add to an existing file instead of refusing to overwrite it.

    Returns
    -------
    ImportResult

    Raises
    ------
    ValueError
        Bad settings or files (one line naming the file, line and column where it applies).
    OSError
        A file cannot be read (a one-line :class:`FileNotFoundError` or :class:`IsADirectoryError`
        naming it), ``out`` is not a folder (:class:`NotADirectoryError`) or cannot be created, or
        the disk is full (:class:`fmu_models.files.DiskFullError`).
    """
    files = [Path(f) for f in files]
    inputs, states = [str(c) for c in inputs], [str(c) for c in states]
    labels = parse_labels(f"{k}={v}" for k, v in labels.items()) if isinstance(labels, dict) else parse_labels(labels)
    _check_settings(target, inputs, states, time, dt, window, hold, max_gap, labels)
    if not files:
        raise ValueError("no CSV file given")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"{out}: exists and is not a folder")
    path = out / TARGETS[target]
    stored = _stored_files(out)
    for key, (_, _, _, attrs) in stored.items():
        _check_channels(out / TARGETS[key], attrs, inputs, states)
    settings = {"target": target, "files": [f.name for f in files], "time": time, "inputs": inputs,
                "states": states, "dt": dt, "window": window, "hold": hold, "max_gap": max_gap, "labels": labels}
    result: dict = {}  # the assembly's ImportResult
    job = _import_job(out, files, settings, stored, append, result)
    if path.exists() and read_job_attrs(path)[0] == job.hash:
        return _done_result(path, target, stored[target])
    if path.exists() and not append:
        raise ValueError(f"{path} exists; use append (--append) to add to it, or remove it")
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(f"{out}: cannot create the folder ({exc.strerror or exc})") from None
    try:
        run_job(job)
    except (ValueError, OSError):
        shutil.rmtree(out / job.parts, ignore_errors=True)  # a bad file: nothing to resume
        if created:
            shutil.rmtree(out, ignore_errors=True)
        raise
    return result["value"]


# ---------------------------------------------------------------------------- the import as a job
def _import_job(out: Path, files, settings: dict, stored: dict, append: bool, result: dict) -> DataJob:
    """One task per CSV file (read into a part), assembled into the target file (its
    :class:`ImportResult` put in ``result["value"]``)."""
    target = settings["target"]
    stamps = []
    for f in files:
        try:
            st = f.stat()
            stamps.append({"path": str(f.resolve()), "size": st.st_size, "mtime_ns": st.st_mtime_ns})
        except OSError:
            stamps.append({"path": str(f), "size": None, "mtime_ns": None})  # read_recording names the problem
    config = {"import": settings, "files": stamps, "append": bool(append)}
    parts = f".parts-import-{target}"
    reader = _CsvReader(tuple(files), settings["time"], tuple(settings["inputs"]), tuple(settings["states"]),
                        out / parts)
    assemble = functools.partial(_assemble_import, out, files, settings, stored, result=result)
    tasks = tuple(Task("csv", i, np.zeros(0)) for i in range(len(files)))
    return DataJob(out, config, package_versions("python", "anchortools", "numpy", "h5py"), tasks, reader, assemble,
                   (TARGETS[target],), parts=parts, mismatch="another import", restart=True, replace=True)


class _CsvReader:
    """The task of an import: read file ``task.index`` into a part (in this process, in order)."""

    def __init__(self, files, time, inputs, states, parts: Path):
        self.files, self.time, self.inputs, self.states, self.parts = files, time, list(inputs), list(states), parts
        self.first = None

    def __call__(self, plant, task) -> dict:
        if task.index and self.first is None:  # the first file was read before a kill: its part
            with np.load(self.parts / Task("csv", 0, np.zeros(0)).part_name, allow_pickle=False) as z:
                self.first = _recording_from_part(self.files[0], dict(z))
        rec = read_recording(self.files[task.index], self.time, self.inputs, self.states,
                             like=self.first if task.index else None)
        if task.index == 0:
            self.first = rec
        return _recording_part(rec)


def _recording_part(rec: Recording) -> dict:
    """A :class:`Recording` as the arrays of a part (its other fields as JSON in ``rec_meta``)."""
    arrays, meta = {}, {}
    for f in dataclasses.fields(rec):
        value = getattr(rec, f.name)
        if isinstance(value, np.ndarray):
            arrays[f"rec_{f.name}"] = value
        elif f.name != "path":
            meta[f.name] = value.item() if isinstance(value, np.generic) else value
    arrays["rec_meta"] = np.array(json.dumps(meta))
    return arrays


def _recording_from_part(path: Path, part: dict) -> Recording:
    arrays = {k[4:]: part[k] for k in part if k.startswith("rec_") and k != "rec_meta"}
    return Recording(path=Path(path), **json.loads(str(part["rec_meta"])), **arrays)


def _done_result(path: Path, target: str, stored) -> ImportResult:
    """The result of an import that had completed (its file carries the import's hash)."""
    x, _, dt, attrs = stored
    last = (attrs.get("counts") or {}).get("imports", [{}])[-1]
    if target == "static":
        return ImportResult(path, target, int(last.get("n_added", 0)), len(x), last)
    return ImportResult(path, target, int(last.get("n_added", 0)), len(x), last, dt, x.shape[1])


def _assemble_import(out: Path, files, settings: dict, stored: dict, parts, attrs, *, result: dict) -> dict:
    """Write the target file from the parts (one :class:`Recording` each); ``result["value"]``
    receives the :class:`ImportResult`."""
    target, time, inputs, states = settings["target"], settings["time"], settings["inputs"], settings["states"]
    dt, window, hold, max_gap, labels = (settings[k] for k in ("dt", "window", "hold", "max_gap", "labels"))
    recordings = [_recording_from_part(files[t.index], p) for t, p in zip(parts.tasks("csv"), parts.arrays("csv"))]
    path = out / TARGETS[target]
    old = stored.get(target)
    if target == "static":
        u, x, counts = _equilibria(recordings, hold)
        waveforms = None
    else:
        dt = _trajectory_dt(out, target, stored, dt, recordings, max_gap)
        if window is not None:
            steps = round(window / dt)
            if steps < 2 or abs(steps * dt - window) > 1e-6 * window:
                raise ValueError(f"window (--window) {window:g} s is not a whole number (>= 2) of samples of "
                                 f"dt = {dt:g} s")
        else:
            steps = old[0].shape[1] if old is not None else None
        x, u, waveforms, counts = _trajectories(recordings, dt, steps, max_gap, labels)
    n_added = len(x)
    counts["n_added"] = n_added
    plant = {"name": PLANT_NAME, "class": "CSV recording",
             "files": [{"name": r.name, "sha256": r.sha256} for r in recordings], "time": time, "inputs": inputs, "states": states, "n_x": len(states), "n_u": len(inputs)}
    imports, params = [counts], [settings]
    if old is not None:
        old_x, old_u, _, old_attrs = old
        if old_x.shape[1:] != x.shape[1:]:
            raise ValueError(f"{path} holds trajectories of T = {old_x.shape[1]}, this import T = {x.shape[1]}: "
                             "appended trajectories need the same length (--window)")
        x, u = np.concatenate([old_x, x]), np.concatenate([old_u, u])
        plant["files"] = old_attrs["plant"].get("files", []) + plant["files"]
        imports = (old_attrs.get("counts") or {}).get("imports", []) + imports
        params = (old_attrs.get("parameters") or {}).get("imports", []) + params
        if waveforms is not None:
            waveforms = (old_attrs.get("waveforms") or [{}] * len(old_x)) + waveforms
    file_counts = Counts(len(x), len(x), details={"imports": imports})
    file_attrs = {"layout": StateLayout.flat(len(states), states).to_dict(), "plant": plant,
                  "parameters": {"imports": params}, "versions": attrs["versions"], "job": attrs["job"]}
    if target == "static":
        write_equilibria(path, u, x, file_counts, file_attrs)
        result["value"] = ImportResult(path, target, n_added, len(x), counts)
    else:
        write_trajectories(path, x, u, dt, file_counts, dict(file_attrs, waveforms=waveforms))
        result["value"] = ImportResult(path, target, n_added, len(x), counts, dt, x.shape[1])
    return {path.name: file_counts}
