"""Parse log files into raw tables, with spreadsheet row numbers (SPEC section 1).

Each loader turns one file into a `RawTable`: the column names and, for every data row,
its raw cell values (strings for CSV; JSON or Arrow scalars otherwise) and its row number.
Nothing here knows about tasks; problems that stop a file from being read at all (bad
encoding, malformed CSV, unreadable parquet, an empty file) are returned as messages.

Row numbers are what a spreadsheet shows, so that ``file:row`` can be found by eye:

- CSV: the header is row 1 and the first data row is row 2; a row is a CSV record (a
  quoted cell may span lines), and blank lines keep their number.
- JSONL: the line number (1-based); there is no header.
- Parquet: the first data row is row 2, as if the file were saved as CSV with a header.
"""

from __future__ import annotations

import csv
import io
import json
import os
from typing import NamedTuple

LOG_SUFFIXES = (".csv", ".jsonl", ".parquet")


class RawTable(NamedTuple):
    """One file's cells before any checks.

    Attributes:
      path: the file as the user named it (used in messages).
      columns: column names in file order, without duplicates.
      values: column name -> raw value of each data row (None where the row has no cell).
      rows: the spreadsheet row number of each data row.
      header_row: row number of the header (1 for CSV, None where there is none).
    """

    path: str
    columns: list
    values: dict
    rows: list
    header_row: int | None


def suffix(path: str) -> str:
    return os.path.splitext(path)[1].lower()


def expand_paths(paths) -> tuple[list[str], list[str]]:
    """Files named by ``paths`` (a path or a list of paths; directories are listed).

    Returns the files (display names, each once) and problems with the paths themselves.
    Inside a directory, only files ending in .csv, .jsonl or .parquet are taken (sorted by
    name, not recursive; hidden files skipped).
    """
    if isinstance(paths, (str, bytes, os.PathLike)):
        paths = [paths]
    files: list[str] = []
    problems: list[str] = []
    seen: set[str] = set()

    def add(name: str) -> None:
        key = os.path.realpath(name)
        if key not in seen:
            seen.add(key)
            files.append(name)

    paths = list(paths)
    if not paths:
        problems.append("no log files given")
    for p in paths:
        name = os.fsdecode(p)
        if os.path.isdir(name):
            found = sorted(
                entry
                for entry in os.listdir(name)
                if not entry.startswith(".") and suffix(entry) in LOG_SUFFIXES and os.path.isfile(os.path.join(name, entry))
            )
            if not found:
                problems.append(f"{name}: directory has no {', '.join(LOG_SUFFIXES)} files")
            for entry in found:
                add(os.path.join(name, entry))
        elif not os.path.exists(name):
            problems.append(f"{name}: no such file or directory")
        elif suffix(name) not in LOG_SUFFIXES:
            problems.append(f"{name}: unsupported file type {suffix(name) or '(none)'!r} (expected one of: {', '.join(LOG_SUFFIXES)})")
        else:
            add(name)
    return files, problems


def load(path: str) -> tuple[RawTable | None, list[str]]:
    """Parse one file by its extension. Returns (table or None, problems)."""
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        return None, [f"{path}: cannot read file ({e.strerror or e})"]
    kind = suffix(path)
    if kind == ".csv":
        return _load_csv(path, data)
    if kind == ".jsonl":
        return _load_jsonl(path, data)
    return _load_parquet(path, data)


def _line_of(data: bytes, offset: int) -> int:
    return data.count(b"\n", 0, offset) + 1


def _dedupe(path: str, names: list, row: int | None) -> tuple[list, list[str]]:
    where = f"{path}:{row}" if row is not None else path
    out, problems = [], []
    for name in names:
        if name in out:
            problems.append(f"{where}: duplicate column {name!r}")
        else:
            out.append(name)
    return out, problems


def _load_csv(path: str, data: bytes):
    if not data.strip():
        return None, [f"{path}: empty file"]
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        return None, [f"{path}:{_line_of(data, e.start)}: not UTF-8 text (byte 0x{data[e.start]:02x})"]
    reader = csv.reader(io.StringIO(text, newline=""))
    cells: list = []
    rows: list = []
    problems: list = []
    header: list | None = None
    header_width = 0
    row = 0
    try:
        for record in reader:
            row += 1
            if header is None:
                header_width = len(record)
                header, problems = _dedupe(path, record, 1)
                positions = [record.index(name) for name in header]
                cells = [[] for _ in header]
                continue
            if not any(cell.strip() for cell in record):
                continue  # a blank row: skipped, but it keeps its row number
            if len(record) > header_width:
                problems.append(f"{path}:{row}: row has {len(record)} cells but the header has {header_width}")
            # a short row (e.g. a file cut mid-line) lacks cells: None, reported as missing values
            width = len(record)
            for column, i in zip(cells, positions):
                column.append(record[i] if i < width else None)
            rows.append(row)
    except csv.Error as e:
        return None, problems + [f"{path}:{reader.line_num}: malformed CSV ({e})"]
    if not rows:
        return None, problems + [f"{path}: empty file (a header but no data rows)"]
    return RawTable(path, header, dict(zip(header, cells)), rows, 1), problems


_JSON_TYPE = {list: "an array", str: "a string", int: "a number", float: "a number", bool: "a boolean", type(None): "null"}


def _load_jsonl(path: str, data: bytes):
    if not data.strip():
        return None, [f"{path}: empty file"]
    columns: list = []
    known: set = set()
    cells, rows, problems = [], [], []
    for number, line in enumerate(data.split(b"\n"), start=1):
        if number == 1 and line.startswith(b"\xef\xbb\xbf"):
            line = line[3:]
        if not line.strip():
            continue
        try:
            obj = json.loads(line.decode("utf-8"))
        except UnicodeDecodeError as e:
            problems.append(f"{path}:{number}: not UTF-8 text (byte 0x{line[e.start]:02x})")
            continue
        except (ValueError, RecursionError) as e:
            detail = f"{e.msg} at column {e.colno}" if isinstance(e, json.JSONDecodeError) else _reason(e)
            problems.append(f"{path}:{number}: invalid JSON ({detail})")
            continue
        if not isinstance(obj, dict):
            problems.append(f"{path}:{number}: expected a JSON object, got {_JSON_TYPE.get(type(obj), type(obj).__name__)}")
            continue
        for name in obj:
            if name not in known:
                known.add(name)
                columns.append(name)
        cells.append(obj)
        rows.append(number)
    if not cells and not problems:
        return None, [f"{path}: empty file"]
    if not cells:
        return None, problems
    values = {name: [obj.get(name) for obj in cells] for name in columns}
    return RawTable(path, columns, values, rows, None), problems


def _load_parquet(path: str, data: bytes):
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(pa.BufferReader(data))
        names = list(table.column_names)
        num_rows = table.num_rows
    except Exception as e:  # pyarrow raises many types (ArrowInvalid, OSError, UnicodeDecodeError, ...)
        return None, [f"{path}: unreadable parquet file ({_reason(e)})"]
    if num_rows == 0:
        return None, [f"{path}: empty file (no rows)"]
    columns, problems = _dedupe(path, names, None)
    values = {}
    for name in columns:
        try:
            values[name] = table.column(names.index(name)).to_pylist()
        except Exception as e:  # exotic Arrow types with no Python form, or corrupt pages
            problems.append(f"{path}: column {name!r}: cannot read values ({_reason(e)})")
            values[name] = [None] * num_rows
    return RawTable(path, columns, values, list(range(2, num_rows + 2)), None), problems


def _reason(error: Exception, width: int = 120) -> str:
    text = str(error).strip().splitlines()
    text = f"{type(error).__name__}: {text[0]}" if text else type(error).__name__
    return text if len(text) <= width else text[: width - 3] + "..."
