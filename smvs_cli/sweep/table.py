"""The sweep's table as CSV: one file per chunk (``chunk-00012.csv``, written atomically),
merged into ``table.csv`` when every chunk is done.

CSV because it needs no dependency (Parquet through pyarrow would add one), every tool reads
it, and a float written as ``repr`` reads back to the same bits; ``None`` (a metric that does
not apply, u+ of a continuous law) is an empty field."""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..outputs import write_bytes_atomic

__all__ = ["CHUNK_GLOB", "chunk_path", "merge", "read_table", "write_rows"]

CHUNK_GLOB = "chunk-*.csv"


def chunk_path(out: Path, i: int) -> Path:
    return out / f"chunk-{i:05d}.csv"


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def rows_text(columns: Sequence[str], rows: Sequence[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in columns])
    return buf.getvalue()


def write_rows(path: Path, columns: Sequence[str], rows: Sequence[dict[str, Any]]) -> None:
    """The rows as CSV at ``path`` (through ``NAME.part``, renamed when complete)."""
    write_bytes_atomic(path, rows_text(columns, rows).encode())


def merge(out: Path, n_chunks: int, dest: Path) -> int:
    """Concatenate the chunks 0..n_chunks-1 into ``dest`` (one header); return the rows."""
    header: str | None = None
    body: list[str] = []
    for i in range(n_chunks):
        lines = chunk_path(out, i).read_text().splitlines(keepends=True)
        if header is None:
            header = lines[0]
        body.extend(lines[1:])
    write_bytes_atomic(dest, ((header or "") + "".join(body)).encode())
    return len(body)


def _value(text: str) -> Any:
    if text == "":
        return None
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def read_table(path: Path) -> list[dict[str, Any]]:
    """The table's rows, numbers as int or float, empty fields as None."""
    with open(path, newline="") as f:
        return [{k: _value(v) for k, v in row.items()} for row in csv.DictReader(f)]
