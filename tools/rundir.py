"""The run directory: what one closed-loop run leaves behind, as a library (docs/tools.md).

    with RunWriter.create(out, scenario={"name": "dlc", "params": {...}}, options={...},
                          bus_spec="embedded:ddev0") as run:
        run.bus.write(msg)              # every frame -> bus.log (candump -L)
        run.truth.write_row(row)        # plant.vehicle.TRUTH_COLUMNS order -> truth.csv
        run.ecu.write_row(row)          # ECU_COLUMNS order -> ecu.csv
        run.finish(summary_fields)      # summary.json with complete: true

`create` refuses an unwritable or non-empty directory before anything is written. The
writers buffer (bounded memory, whole lines per write), and leaving the `with` block by an
exception - Ctrl-C included - flushes them and writes summary.json with `complete: false` and
the reason, so a truncated run is still a valid run directory. A provisional summary
(`complete: false`, reason "run in progress") is written at creation, so even a killed run
says it is incomplete.

`validate_run_dir(path) -> list[str]` checks the whole contract (streaming, bounded memory);
an empty list means valid.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import re
import tempfile
import time
import warnings
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Final

import can
import numpy as np
import numpy.typing as npt

from dbc.errors import HilError
from dbc.network import Network, load
from plant.vehicle import TRUTH_COLUMNS, WHEELS

FloatArray = npt.NDArray[np.float64]


class RunDirError(HilError):
    """A run directory cannot be created, written or read."""


SCHEMA: Final = "ddev-hil-run/1"

BUS_LOG: Final = "bus.log"
TRUTH_CSV: Final = "truth.csv"
ECU_CSV: Final = "ecu.csv"
SUMMARY_JSON: Final = "summary.json"
TARGET_PATH_CSV: Final = "target_path.csv"
TARGET_SPEED_CSV: Final = "target_speed.csv"
TIMING_CSV: Final = "timing.csv"
REQUIRED_FILES: Final = (BUS_LOG, TRUTH_CSV, ECU_CSV, SUMMARY_JSON)

#: ECU internals at 100 Hz (one row per 10 ms task). `mode` is the ECU_Mode value-table
#: label of dbc/ddev.dbc (INIT, STANDBY, NORMAL, DEGRADED, LIMP_HOME, SAFE_STOP).
ECU_COLUMNS: Final[tuple[str, ...]] = (
    "t_s", "vx_est_mps", "vy_est_mps", "yaw_rate_est_radps", "beta_est_rad", "mu_est",
    "yaw_rate_ref_radps", "mz_request_nm", *(f"torque_cmd_{w}_nm" for w in WHEELS), "mode",
)
ECU_TEXT_COLUMNS: Final = frozenset({"mode"})
#: The scenario's target path in the ground frame (ISO 8855 earth-fixed x, y), any spacing.
TARGET_PATH_COLUMNS: Final = ("x_m", "y_m")
#: The scenario's target speed over time.
TARGET_SPEED_COLUMNS: Final = ("t_s", "speed_mps")
#: Optional per-cycle timing samples (all or a decimation); `task` is one of TASKS.
TIMING_COLUMNS: Final = ("task", "t_s", "exec_us", "jitter_us")
TIMING_TEXT_COLUMNS: Final = frozenset({"task"})

TASKS: Final = ("ecu_1ms", "ecu_10ms", "plant_1ms")
TASK_FIELDS: Final = ("exec_p50_us", "exec_p99_us", "jitter_p99_us", "overruns", "cycles")
FRAME_FIELDS: Final = ("sent", "received", "lost")
SUMMARY_KEYS: Final = ("schema", "complete", "incomplete_reason", "scenario", "options",
                       "duration_s", "bus", "timing", "frames", "e2e_errors", "metrics",
                       "verdicts")

DEFAULT_IFACE: Final = "can0"
_BUFFER_BYTES: Final = 1 << 20  # per file: large enough for few syscalls, small and fixed

# candump -L: "(seconds.micro) iface ID#DATA", FD "ID##<flags hex><DATA>", remote "ID#R[len]".
_CANDUMP_RE: Final = re.compile(
    r"^\((?P<ts>\d+\.\d{6})\) (?P<iface>\S+) (?P<id>[0-9A-F]{3}|[0-9A-F]{8})"
    r"#(?:(?P<fd>#(?P<flags>[0-9A-F]))(?P<fddata>(?:[0-9A-F]{2})*)"
    r"|(?P<rtr>R\d?)|(?P<data>(?:[0-9A-F]{2})*))$")
#: A formatted row of plain floats/ints (what CsvWriter's fast path may write as is).
_NUMBER_ROW: Final = re.compile(r"[0-9.e+\-,]*\n")
_CANFD_BRS: Final = 0x1
_CANFD_ESI: Final = 0x2


# ---------------------------------------------------------------------------------------------
# bus.log
# ---------------------------------------------------------------------------------------------
def candump_line(msg: can.Message, iface: str = DEFAULT_IFACE) -> str:
    """One frame in candump `-L` format, without the newline (what canplayer reads).

    IDs are 3 hex digits (11 bit) or 8 (29 bit) - cantools tells them apart by length - and
    everything is upper case as candump prints it. Error frames are not representable in a
    decodable log and are refused.
    """
    if msg.is_error_frame:
        raise RunDirError("bus.log: error frames are not logged (no DBC decodes them)")
    ts = msg.timestamp
    if not (math.isfinite(ts) and ts >= 0.0):
        raise RunDirError(f"bus.log: frame timestamp {ts!r} is not a finite time >= 0")
    micro = round(ts * 1e6)
    stamp = f"({micro // 1_000_000:010d}.{micro % 1_000_000:06d})"
    can_id = (f"{msg.arbitration_id:08X}" if msg.is_extended_id
              else f"{msg.arbitration_id:03X}")
    if msg.is_fd:
        flags = (_CANFD_BRS if msg.bitrate_switch else 0) | (
            _CANFD_ESI if msg.error_state_indicator else 0)
        return f"{stamp} {iface} {can_id}##{flags:X}{bytes(msg.data).hex().upper()}"
    if msg.is_remote_frame:
        return f"{stamp} {iface} {can_id}#R{msg.dlc if msg.dlc else ''}"
    return f"{stamp} {iface} {can_id}#{bytes(msg.data).hex().upper()}"


def parse_candump_line(line: str, where: str = "line") -> can.Message:
    """Inverse of `candump_line` (strict); `where` names the place in errors."""
    m = _CANDUMP_RE.match(line.rstrip("\r\n"))
    if m is None:
        raise RunDirError(f"{where}: not a candump -L frame: {line.strip()[:80]!r}")
    can_id = int(m["id"], 16)
    extended = len(m["id"]) == 8
    ts = float(m["ts"])
    if m["fd"]:
        flags = int(m["flags"], 16)
        return _data_frame(ts, can_id, extended, bytearray.fromhex(m["fddata"]), m["iface"],
                           True, bool(flags & _CANFD_BRS), bool(flags & _CANFD_ESI))
    if m["rtr"]:
        dlc = int(m["rtr"][1:] or 0)
        return can.Message(timestamp=ts, arbitration_id=can_id, is_extended_id=extended,
                           is_remote_frame=True, dlc=dlc, channel=m["iface"])
    return _data_frame(ts, can_id, extended, bytearray.fromhex(m["data"]), m["iface"],
                       False, False, False)


def _data_frame(ts: float, can_id: int, extended: bool, data: bytearray, channel: str,
                fd: bool, brs: bool, esi: bool) -> can.Message:
    """What can.Message(timestamp=ts, arbitration_id=can_id, is_extended_id=extended,
    data=data, channel=channel, is_fd=fd, bitrate_switch=brs, error_state_indicator=esi)
    builds, without its argument handling: a session reads its whole bus.log back
    (tests/test_rundir.py checks the two are equal)."""
    msg: can.Message = object.__new__(can.Message)
    msg.timestamp = ts
    msg.arbitration_id = can_id
    msg.is_extended_id = extended
    msg.is_remote_frame = False
    msg.is_error_frame = False
    msg.channel = channel
    msg.dlc = len(data)
    msg.data = data
    msg.is_fd = fd
    msg.is_rx = True
    msg.bitrate_switch = brs
    msg.error_state_indicator = esi
    return msg


def _open_text(path: Path, mode: str = "w") -> IO[str]:
    try:
        return open(path, mode, buffering=_BUFFER_BYTES, encoding="ascii", newline="\n")
    except OSError as exc:
        raise RunDirError(f"{path}: cannot open for writing: {exc.strerror}") from exc


class _TextFile:
    """One buffered output file: whole lines per write, flush and close."""

    _f: IO[str] | None

    def flush(self) -> None:
        if self._f is not None:
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


class BusLogWriter(_TextFile, can.Listener):
    """Writes frames to a candump `-L` file; also a python-can Listener (Notifier-ready)."""

    def __init__(self, path: str | os.PathLike[str], iface: str = DEFAULT_IFACE) -> None:
        if not re.fullmatch(r"\S+", iface):
            raise RunDirError(f"bus.log: interface name {iface!r} must be one word")
        self.path = Path(path)
        self.iface = iface
        self.frames = 0
        self._heads: dict[int, str] = {}
        self._f: IO[str] | None = _open_text(self.path)

    def write(self, msg: can.Message) -> None:
        f = self._f
        if f is None:
            raise RunDirError(f"{self.path}: written after close")
        ts = msg.timestamp
        if msg.is_remote_frame or msg.is_error_frame or not 0.0 <= ts < 1e9:
            f.write(candump_line(msg, self.iface) + "\n")  # rare shapes, or the error
            self.frames += 1
            return
        # Fast path for data frames (every frame of a session): the text before the data
        # depends only on ID, format and FD flags, so it is built once per frame shape; the
        # rest is one f-string. Same bytes as candump_line (tests/test_rundir.py).
        key = (msg.arbitration_id | (msg.is_extended_id << 29) | (msg.is_fd << 30)
               | (bool(msg.bitrate_switch) << 31) | (bool(msg.error_state_indicator) << 32))
        head = self._heads.get(key)
        if head is None:
            head = self._heads[key] = self._head(msg)
        sec, micro = divmod(round(ts * 1e6), 1_000_000)
        f.write(f"({sec:010d}.{micro:06d}){head}{msg.data.hex().upper()}\n")
        self.frames += 1

    def _head(self, msg: can.Message) -> str:
        """' IFACE ID#' or ' IFACE ID##F' of a data frame (see candump_line)."""
        can_id = (f"{msg.arbitration_id:08X}" if msg.is_extended_id
                  else f"{msg.arbitration_id:03X}")
        if msg.is_fd:
            flags = (_CANFD_BRS if msg.bitrate_switch else 0) | (
                _CANFD_ESI if msg.error_state_indicator else 0)
            return f" {self.iface} {can_id}##{flags:X}"
        return f" {self.iface} {can_id}#"

    def on_message_received(self, msg: can.Message) -> None:
        self.write(msg)

    def stop(self) -> None:  # can.Listener API
        self.close()


def read_bus_log(path: str | os.PathLike[str]) -> Iterator[can.Message]:
    """Frames of a candump -L file, streamed (strict: a malformed line raises)."""
    p = Path(path)
    try:
        f = open(p, encoding="ascii", errors="replace")  # noqa: SIM115 (with f: below; open errors reported first)
    except OSError as exc:
        raise RunDirError(f"{p}: cannot read: {exc.strerror}") from exc
    with f:
        for n, line in enumerate(f, 1):
            if line.strip():
                yield parse_candump_line(line, f"{p}:{n}")


# ---------------------------------------------------------------------------------------------
# CSV files
# ---------------------------------------------------------------------------------------------
def _cell(value: object) -> str:
    # repr of a float is the shortest text that reads back to the same float, so CSVs are
    # lossless and byte-identical between identical runs.
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, float):
        return float.__repr__(value)  # also for np.float64, whose repr names its type
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        if not value or any(c in value for c in ',"\r\n'):
            raise RunDirError(f"text cell {value!r} must be non-empty, without commas or quotes")
        return value
    try:
        return repr(float(value))  # type: ignore[arg-type]  # numpy scalars
    except (TypeError, ValueError):
        raise RunDirError(f"cell {value!r} is neither a number nor text") from None


class CsvWriter(_TextFile):
    """A CSV with a fixed header; rows are checked for length and finiteness."""

    def __init__(self, path: str | os.PathLike[str], columns: Sequence[str],
                 text_columns: frozenset[str] = frozenset()) -> None:
        self.path = Path(path)
        self.columns = tuple(columns)
        self._numeric = tuple(i for i, c in enumerate(self.columns) if c not in text_columns)
        self._all_numeric = len(self._numeric) == len(self.columns)
        self._fmt = ",".join(["%r"] * len(self.columns)) + "\n"
        self.rows = 0
        self._f: IO[str] | None = _open_text(self.path)
        self._f.write(",".join(self.columns) + "\n")

    def write_row(self, row: Sequence[object]) -> None:
        if self._f is None:
            raise RunDirError(f"{self.path}: written after close")
        if len(row) != len(self.columns):
            raise RunDirError(f"{self.path.name}: row {self.rows + 1} has {len(row)} values, "
                              f"header has {len(self.columns)}")
        if self._all_numeric:
            # Fast path for the 1 kHz truth rows: one sum finds any NaN/inf, and one
            # %-format with "%r" per column formats the row (a float's %r is float.__repr__,
            # an int's is str(): the texts _cell gives). Anything else - bool ("True"), numpy
            # scalars ("np.float64(...)"), text - leaves a character outside [0-9.e+-,] and
            # takes the checked path, so the output is the same as _cell's for every row.
            try:
                total = sum(row)  # type: ignore[arg-type]
                text = self._fmt % tuple(row)
            except TypeError:
                pass
            else:
                if math.isfinite(total) and _NUMBER_ROW.fullmatch(text):
                    self._f.write(text)
                    self.rows += 1
                    return
        for i in self._numeric:
            v = row[i]
            if isinstance(v, str) or not math.isfinite(v):  # type: ignore[arg-type]
                raise RunDirError(f"{self.path.name}: row {self.rows + 1}: column "
                                  f"{self.columns[i]} = {v!r} is not a finite number")
        self._f.write(",".join(map(_cell, row)) + "\n")
        self.rows += 1

    def write_mapping(self, values: Mapping[str, object]) -> None:
        try:
            self.write_row([values[c] for c in self.columns])
        except KeyError as exc:
            raise RunDirError(f"{self.path.name}: row {self.rows + 1} lacks column "
                              f"{exc.args[0]}") from None



@dataclass(frozen=True)
class Table:
    """A CSV read into columns: numbers as float lists, text columns as str lists (read_csv),
    or float arrays (tools.report's truth, from read_columns)."""

    columns: tuple[str, ...]
    data: dict[str, list[Any]] | dict[str, FloatArray]

    def __len__(self) -> int:
        return len(self.data[self.columns[0]]) if self.columns else 0

    def __getitem__(self, name: str) -> list[Any] | FloatArray:
        return self.data[name]


def _open_csv(path: str | os.PathLike[str], reader: str, every: int
              ) -> tuple[Path, IO[str], list[str]]:
    """(path, the file positioned after its header, the header's names) for the readers;
    the file is closed again when this raises."""
    if every < 1:
        raise RunDirError(f"{reader}: every = {every} must be >= 1")
    p = Path(path)
    try:
        f = open(p, encoding="ascii", newline="")  # noqa: SIM115 (returned open)
    except OSError as exc:
        raise RunDirError(f"{p}: cannot read: {exc.strerror}") from exc
    try:
        header = f.readline()
    except UnicodeDecodeError as exc:
        f.close()
        raise RunDirError(f"{p}: not an ASCII CSV ({exc.reason})") from exc
    if not header.endswith("\n"):
        f.close()
        raise RunDirError(f"{p}: empty (no header)")
    return p, f, header.rstrip("\n").split(",")


def read_csv(path: str | os.PathLike[str], text_columns: frozenset[str] = frozenset(),
             every: int = 1) -> Table:
    """Read a run-directory CSV, streamed, keeping every `every`-th data row (1 = all).

    A last line without newline (a killed writer) is dropped.
    """
    p, f, header = _open_csv(path, "read_csv", every)
    with f:
        try:
            columns = tuple(header)
            data: dict[str, list[Any]] = {c: [] for c in columns}
            cols = [data[c] for c in columns]
            numeric = [c not in text_columns for c in columns]
            if all(numeric) and every == 1:
                _read_numeric_rows(f, p, columns, cols)
                return Table(columns, data)
            for n, line in enumerate(f, 2):
                if not line.endswith("\n"):
                    break
                if (n - 2) % every:
                    continue
                row = line.rstrip("\n").split(",")
                if len(row) != len(columns):
                    raise RunDirError(f"{p}:{n}: {len(row)} values, header has {len(columns)}")
                for i, cell in enumerate(row):
                    if numeric[i]:
                        try:
                            cols[i].append(float(cell))
                        except ValueError:
                            raise RunDirError(f"{p}:{n}: column {columns[i]} = {cell!r} is "
                                              "not a number") from None
                    else:
                        cols[i].append(cell)
        except UnicodeDecodeError as exc:
            raise RunDirError(f"{p}: not an ASCII CSV ({exc.reason})") from exc
    return Table(columns, data)


_CSV_CHUNK: Final = 2048  # rows parsed before they are moved into the columns


def _read_numeric_rows(f: IO[str], p: Path, columns: tuple[str, ...],
                       cols: list[list[Any]]) -> None:
    """read_csv for an all-numeric file, every row: each line is converted by one
    map(float, ...) and a chunk of rows is transposed into the columns at once (the
    per-cell loop of the general path costs more than the parsing). Same values and the
    same errors as the general path."""
    width = len(columns)
    chunk: list[list[float]] = []
    n = 1
    for n, line in enumerate(f, 2):
        if not line.endswith("\n"):
            break
        row = line[:-1].split(",")
        if len(row) != width:
            raise RunDirError(f"{p}:{n}: {len(row)} values, header has {width}")
        try:
            chunk.append(list(map(float, row)))
        except ValueError:
            bad = next(i for i, cell in enumerate(row) if not _is_float(cell))
            raise RunDirError(f"{p}:{n}: column {columns[bad]} = {row[bad]!r} is not a "
                              "number") from None
        if len(chunk) == _CSV_CHUNK:
            _transpose_into(chunk, cols)
    _transpose_into(chunk, cols)


def _transpose_into(chunk: list[list[float]], cols: list[list[Any]]) -> None:
    if chunk:
        for col, values in zip(cols, zip(*chunk, strict=True), strict=True):
            col.extend(values)
        chunk.clear()


def _is_float(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _complete_lines(f: Iterable[str]) -> Iterator[str]:
    """The lines of f without a last line that lacks its newline (a killed writer), as
    read_csv drops it."""
    prev: str | None = None
    for line in f:
        if prev is not None:
            yield prev
        prev = line
    if prev is not None and prev.endswith("\n"):
        yield prev


def read_columns(path: str | os.PathLike[str], names: Sequence[str], every: int = 1
                 ) -> dict[str, FloatArray]:
    """Some numeric columns of a run-directory CSV as float arrays, keeping every
    `every`-th data row (1 = all); a last line without newline is dropped.

    The same values as read_csv, bit for bit (numpy's C parser rounds decimal strings
    correctly, as float() does; tested), at ~5x less CPU, and only the columns asked for in
    memory: 8 bytes a value instead of a Python float in a list (~32 bytes), for a few of
    truth.csv's ~50 columns. A 1800 s session's truth.csv (1.8 M rows) is what read_csv
    cannot hold (~3 GB by count); this reads 7 columns of it in ~0.1 GB."""
    p, f, header = _open_csv(path, "read_columns", every)
    with f:
        try:
            missing = [n for n in names if n not in header]
            if missing:
                raise RunDirError(f"{p}: no column {missing[0]!r}")
            idx = [header.index(n) for n in names]
            lines: Iterable[str] = _complete_lines(f)
            if every > 1:
                lines = itertools.islice(lines, 0, None, every)
            with warnings.catch_warnings():
                # A header-only file (a run stopped before its first row) is empty columns
                # here, as in read_csv, not a warning.
                warnings.filterwarnings("ignore", "loadtxt: input contained no data",
                                        UserWarning)
                data = np.loadtxt(lines, delimiter=",", usecols=idx, ndmin=2, dtype=float,
                                  comments=None)
        except ValueError as exc:
            # numpy's message names the row and column; one line, as HilError wants it.
            msg = " ".join(str(exc).split())
            raise RunDirError(f"{p}: not a numeric CSV: {msg}") from None
        except UnicodeDecodeError as exc:
            raise RunDirError(f"{p}: not an ASCII CSV ({exc.reason})") from exc
    if data.shape[0] == 0:
        data = np.empty((0, len(names)))
    return {n: np.ascontiguousarray(data[:, j]) for j, n in enumerate(names)}


# ---------------------------------------------------------------------------------------------
# summary.json
# ---------------------------------------------------------------------------------------------
def write_json_atomic(path: Path, obj: Mapping[str, Any]) -> None:
    """Write JSON via a temporary file and rename, so a reader never sees half a file."""
    text = json.dumps(obj, indent=2, sort_keys=False, allow_nan=False) + "\n"
    fd, tmp = tempfile.mkstemp(prefix=".summary.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def empty_summary(scenario: Mapping[str, Any], options: Mapping[str, Any],
                  bus_spec: str) -> dict[str, Any]:
    """The skeleton every summary.json starts from (see docs/tools.md for each key)."""
    return {
        "schema": SCHEMA,
        "complete": False,
        "incomplete_reason": "run in progress",
        "scenario": dict(scenario),
        "options": dict(options),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "duration_s": 0.0,
        "bus": {"spec": bus_spec, "load_percent": None},
        "timing": {},
        "frames": {},
        "e2e_errors": {},
        "metrics": {},
        "verdicts": {},
    }


def read_summary(path: str | os.PathLike[str]) -> dict[str, Any]:
    """summary.json of a run directory (or the file itself), parsed."""
    p = Path(path)
    if p.is_dir():
        p = p / SUMMARY_JSON
    try:
        obj = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise RunDirError(f"{p}: cannot read: {exc.strerror}") from exc
    except json.JSONDecodeError as exc:
        raise RunDirError(f"{p}: invalid JSON at line {exc.lineno}: {exc.msg}") from exc
    if not isinstance(obj, dict):
        raise RunDirError(f"{p}: top level is {type(obj).__name__}, expected an object")
    return obj


# ---------------------------------------------------------------------------------------------
# The run writer
# ---------------------------------------------------------------------------------------------
def check_out_dir(out: str | os.PathLike[str]) -> Path:
    """Raise RunDirError unless `out` can become a fresh run directory; write nothing."""
    p = Path(out)
    if p.exists():
        if not p.is_dir():
            raise RunDirError(f"--out {p}: exists and is not a directory")
        if any(p.iterdir()):
            raise RunDirError(f"--out {p}: directory is not empty (choose a new one)")
        if not os.access(p, os.W_OK | os.X_OK):
            raise RunDirError(f"--out {p}: directory is not writable")
        return p
    parent = p.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise RunDirError(f"--out {p}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise RunDirError(f"--out {p}: cannot create it, {parent} is not writable")
    return p


class RunWriter:
    """Owns the files of one run directory while the run is going (see module docstring)."""

    def __init__(self, path: Path, summary: dict[str, Any], iface: str) -> None:
        self.path = path
        self.summary = summary
        self.bus = BusLogWriter(path / BUS_LOG, iface)
        self.truth = CsvWriter(path / TRUTH_CSV, TRUTH_COLUMNS)
        self.ecu = CsvWriter(path / ECU_CSV, ECU_COLUMNS, ECU_TEXT_COLUMNS)
        self._optional: dict[str, CsvWriter] = {}
        self.finished = False
        write_json_atomic(path / SUMMARY_JSON, summary)

    @classmethod
    def create(cls, out: str | os.PathLike[str], *, scenario: Mapping[str, Any],
               options: Mapping[str, Any], bus_spec: str,
               iface: str = DEFAULT_IFACE) -> RunWriter:
        p = check_out_dir(out)
        summary = empty_summary(scenario, options, bus_spec)
        try:
            json.dumps(summary, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise RunDirError(f"summary.json: scenario/options not JSON-serialisable: "
                              f"{exc}") from exc
        try:
            p.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RunDirError(f"--out {p}: cannot create: {exc.strerror}") from exc
        return cls(p, summary, iface)

    def _table(self, name: str, columns: Sequence[str],
               text: frozenset[str] = frozenset()) -> CsvWriter:
        w = self._optional.get(name)
        if w is None:
            w = self._optional[name] = CsvWriter(self.path / name, columns, text)
        return w

    @property
    def target_path(self) -> CsvWriter:
        """target_path.csv (x_m, y_m), created on first use."""
        return self._table(TARGET_PATH_CSV, TARGET_PATH_COLUMNS)

    @property
    def target_speed(self) -> CsvWriter:
        """target_speed.csv (t_s, speed_mps), created on first use."""
        return self._table(TARGET_SPEED_CSV, TARGET_SPEED_COLUMNS)

    @property
    def timing(self) -> CsvWriter:
        """timing.csv (task, t_s, exec_us, jitter_us), created on first use."""
        return self._table(TIMING_CSV, TIMING_COLUMNS, TIMING_TEXT_COLUMNS)

    def _writers(self) -> list[BusLogWriter | CsvWriter]:
        return [self.bus, self.truth, self.ecu, *self._optional.values()]

    def flush(self) -> None:
        for w in self._writers():
            w.flush()

    def finish(self, fields: Mapping[str, Any] | None = None, *, complete: bool = True,
               reason: str | None = None) -> dict[str, Any]:
        """Close every file and write the final summary.json (merged with `fields`)."""
        if self.finished:
            return self.summary
        if not complete and not reason:
            raise RunDirError("an incomplete run needs a reason")
        for w in self._writers():
            w.close()
        self.summary.update(fields or {})
        self.summary["complete"] = complete
        self.summary["incomplete_reason"] = None if complete else reason
        try:
            write_json_atomic(self.path / SUMMARY_JSON, self.summary)
        except (TypeError, ValueError) as exc:
            self.summary = {**empty_summary(self.summary["scenario"], self.summary["options"],
                                            self.summary["bus"]["spec"]),
                            "complete": False,
                            "incomplete_reason": f"summary not serialisable: {exc}"}
            write_json_atomic(self.path / SUMMARY_JSON, self.summary)
            raise RunDirError(f"summary.json: not serialisable: {exc}") from exc
        self.finished = True
        return self.summary

    def __enter__(self) -> RunWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is None:
            self.finish()
        elif not self.finished:
            if issubclass(exc_type, KeyboardInterrupt):
                reason = "interrupted (Ctrl-C)"
            else:
                reason = f"{exc_type.__name__}: {' '.join(str(exc).split())}"[:300]
            self.finish(complete=False, reason=reason)


# ---------------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------------
def _is_num(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _validate_summary(s: Mapping[str, Any]) -> list[str]:
    out = []
    name = SUMMARY_JSON
    for key in SUMMARY_KEYS:
        if key not in s:
            out.append(f"{name}: missing key '{key}'")
    if out:
        return out
    if s["schema"] != SCHEMA:
        out.append(f"{name}: schema {s['schema']!r}, expected {SCHEMA!r}")
    if not isinstance(s["complete"], bool):
        out.append(f"{name}: complete = {s['complete']!r} is not true/false")
    elif not s["complete"] and not (isinstance(s["incomplete_reason"], str)
                                    and s["incomplete_reason"]):
        out.append(f"{name}: complete is false but incomplete_reason is empty")
    for key in ("scenario", "options", "bus", "timing", "frames", "e2e_errors", "metrics",
                "verdicts"):
        if not isinstance(s[key], dict):
            out.append(f"{name}: '{key}' is {type(s[key]).__name__}, expected an object")
    if out:
        return out
    if not isinstance(s["scenario"].get("name"), str):
        out.append(f"{name}: scenario.name missing or not text")
    if not _is_num(s["duration_s"]) or s["duration_s"] < 0:
        out.append(f"{name}: duration_s = {s['duration_s']!r} is not a time >= 0")
    if not isinstance(s["bus"].get("spec"), str):
        out.append(f"{name}: bus.spec missing or not text")
    load_ = s["bus"].get("load_percent")
    if load_ is not None and not (_is_num(load_) and 0 <= load_ <= 100):
        out.append(f"{name}: bus.load_percent = {load_!r} is not in [0, 100]")
    # A finished run must report every task; an interrupted one reports what it has.
    tasks = TASKS if s["complete"] else tuple(s["timing"])
    for task in tasks:
        entry = s["timing"].get(task)
        if not isinstance(entry, dict):
            out.append(f"{name}: timing.{task} missing")
            continue
        for field in TASK_FIELDS:
            v = entry.get(field)
            if not _is_num(v) or v < 0:  # type: ignore[operator]
                out.append(f"{name}: timing.{task}.{field} = {v!r} is not a number >= 0")
        for hist in ("exec_hist_us", "jitter_hist_us"):
            if hist in entry:
                out.extend(f"{name}: timing.{task}.{hist}: {p}"
                           for p in _histogram_problems(entry[hist]))
    for msg, entry in s["frames"].items():
        if not isinstance(entry, dict):
            out.append(f"{name}: frames.{msg} is not an object")
            continue
        for field in FRAME_FIELDS:
            v = entry.get(field)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 0):
                out.append(f"{name}: frames.{msg}.{field} = {v!r} is not a count >= 0")
    for msg, entry in s["e2e_errors"].items():
        if not (isinstance(entry, dict) and all(isinstance(v, int) and v >= 0
                                                for v in entry.values())):
            out.append(f"{name}: e2e_errors.{msg} must map statuses to counts >= 0")
    for key, entry in s["metrics"].items():
        if not (isinstance(entry, dict) and (entry.get("value") is None
                                             or _is_num(entry.get("value")))
                and isinstance(entry.get("unit"), str)):
            out.append(f"{name}: metrics.{key} must be {{value: number|null, unit: text}}")
    for key, entry in s["verdicts"].items():
        if not (isinstance(entry, dict) and isinstance(entry.get("pass"), bool)):
            out.append(f"{name}: verdicts.{key} must be {{pass: true|false, ...}}")
    return out


def _histogram_problems(h: object) -> list[str]:
    if not isinstance(h, dict):
        return ["not an object {edges_us, counts}"]
    edges, counts = h.get("edges_us"), h.get("counts")
    if not (isinstance(edges, list) and isinstance(counts, list)):
        return ["needs lists edges_us and counts"]
    if len(edges) != len(counts) + 1:
        return [f"{len(edges)} edges for {len(counts)} counts (need one more edge)"]
    if not all(_is_num(e) for e in edges) or any(
            b <= a for a, b in itertools.pairwise(edges)):
        return ["edges_us must be increasing numbers"]
    if not all(isinstance(c, int) and c >= 0 for c in counts):
        return ["counts must be integers >= 0"]
    return []


def _validate_csv(path: Path, required: Sequence[str], text: frozenset[str],
                  complete: bool, increasing_t: bool = True) -> list[str]:
    """Stream one CSV: header, row lengths, numbers finite, t_s increasing."""
    name = path.name
    try:
        f = open(path, encoding="ascii", newline="")  # noqa: SIM115 (with f: below; open errors reported first)
    except OSError as exc:
        return [f"{name}: cannot read: {exc.strerror}"]
    out: list[str] = []
    with f:
        try:
            header = f.readline()
            if not header.endswith("\n"):
                return [f"{name}: no complete header line"]
            columns = header.rstrip("\n").split(",")
            missing = [c for c in required if c not in columns]
            if missing:
                return [f"{name}: missing column(s) {', '.join(missing)}"]
            numeric = [i for i, c in enumerate(columns) if c not in text]
            t_index = columns.index("t_s") if "t_s" in columns else None
            last_t = -math.inf
            n = 1
            for line in f:
                n += 1
                if not line.endswith("\n"):
                    if complete:
                        out.append(f"{name}:{n}: last line is cut off in a complete run")
                    break
                cells = line.rstrip("\n").split(",")
                if len(cells) != len(columns):
                    out.append(f"{name}:{n}: {len(cells)} values, header has {len(columns)}")
                    break
                for i in numeric:
                    try:
                        v = float(cells[i])
                    except ValueError:
                        v = math.nan
                    if not math.isfinite(v):
                        out.append(f"{name}:{n}: column {columns[i]} = {cells[i]!r} is not "
                                   "a finite number")
                        break
                else:
                    if t_index is not None and increasing_t:
                        t = float(cells[t_index])
                        if t <= last_t:
                            out.append(f"{name}:{n}: t_s = {t!r} does not increase")
                        last_t = t
                if len(out) >= 5:
                    out.append(f"{name}: stopped after 5 problems")
                    break
        except UnicodeDecodeError as exc:
            out.append(f"{name}: not ASCII ({exc.reason})")
    return out


def _validate_bus_log(path: Path, net: Network, complete: bool) -> list[str]:
    out: list[str] = []
    layouts = {(m.frame_id, m.is_extended): m for m in net.messages}
    try:
        f = open(path, encoding="ascii", errors="replace", newline="")  # noqa: SIM115 (with f: below; open errors reported first)
    except OSError as exc:
        return [f"{BUS_LOG}: cannot read: {exc.strerror}"]
    with f:
        for n, line in enumerate(f, 1):
            if not line.endswith("\n"):
                if complete:
                    out.append(f"{BUS_LOG}:{n}: last line is cut off in a complete run")
                break
            try:
                msg = parse_candump_line(line, f"{BUS_LOG}:{n}")
            except RunDirError as exc:
                out.append(str(exc))
            else:
                info = layouts.get((msg.arbitration_id, msg.is_extended_id))
                if info is None:
                    out.append(f"{BUS_LOG}:{n}: frame ID 0x{msg.arbitration_id:X} is not in "
                               f"{net.path.name}")
                elif len(msg.data) != info.length or msg.is_fd != info.is_fd:
                    kind = "FD" if msg.is_fd else "classic"
                    out.append(f"{BUS_LOG}:{n}: {info.name} as {kind} with {len(msg.data)} "
                               f"bytes, the DBC says {'FD' if info.is_fd else 'classic'} with "
                               f"{info.length}")
            if len(out) >= 5:
                out.append(f"{BUS_LOG}: stopped after 5 problems")
                break
    return out


def validate_run_dir(path: str | os.PathLike[str], net: Network | None = None) -> list[str]:
    """Every way the directory breaks the run directory contract; [] when it is valid."""
    p = Path(path)
    if not p.is_dir():
        return [f"{p}: not a directory"]
    problems = [f"{name}: missing" for name in REQUIRED_FILES if not (p / name).is_file()]
    complete = True
    if (p / SUMMARY_JSON).is_file():
        try:
            summary = read_summary(p)
        except RunDirError as exc:
            problems.append(str(exc))
        else:
            problems.extend(_validate_summary(summary))
            complete = summary.get("complete") is True
    if (p / BUS_LOG).is_file():
        problems.extend(_validate_bus_log(p / BUS_LOG, net or load(), complete))
    checks = [(TRUTH_CSV, TRUTH_COLUMNS, frozenset(), True),
              (ECU_CSV, ECU_COLUMNS, ECU_TEXT_COLUMNS, True),
              (TARGET_PATH_CSV, TARGET_PATH_COLUMNS, frozenset(), False),
              (TARGET_SPEED_CSV, TARGET_SPEED_COLUMNS, frozenset(), True),
              (TIMING_CSV, TIMING_COLUMNS, TIMING_TEXT_COLUMNS, False)]
    for name, cols, text, increasing in checks:
        if (p / name).is_file():
            problems.extend(_validate_csv(p / name, cols, text, complete, increasing))
    if (p / ECU_CSV).is_file() and not any(x.startswith(ECU_CSV) for x in problems):
        problems.extend(_validate_modes(p / ECU_CSV, net or load()))
    return problems


def _validate_modes(path: Path, net: Network) -> list[str]:
    sig = net.message("ECU_Status").ct.get_signal_by_name("ECU_Mode")
    labels = {str(v) for v in (sig.choices or {}).values()}
    with open(path, encoding="ascii", newline="") as f:
        index = f.readline().rstrip("\n").split(",").index("mode")
        for n, line in enumerate(f, 2):
            if not line.endswith("\n"):
                break
            mode = line.rstrip("\n").split(",")[index]
            if mode not in labels:
                return [f"{ECU_CSV}:{n}: mode {mode!r} is not an ECU_Mode label "
                        f"({', '.join(sorted(labels))})"]
    return []
