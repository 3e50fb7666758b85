"""Run-directory files: atomic writes, CSV logs that survive being killed, TensorBoard."""

from __future__ import annotations

import csv
import io
import math
import os
import pickle
import re
import tempfile
from pathlib import Path
from typing import Any


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def stale_temporaries(folder: Path, names: set[str]) -> list[Path]:
    """The temporary files that :func:`atomic_write_bytes` left in ``folder`` for a file named
    in ``names`` when it was killed mid-write (they are as large as the file: a checkpoint
    holds the replay buffer). Only a process that holds the folder's run lock may remove
    them: another writer's would be in use."""
    if not Path(folder).is_dir():
        return []
    # mkstemp's names: the prefix, 8 characters of [a-z0-9_], the suffix
    pattern = re.compile(rf"\.({'|'.join(map(re.escape, names))})\.[a-z0-9_]{{8}}\.tmp")
    return sorted(p for p in Path(folder).iterdir() if pattern.fullmatch(p.name) and p.is_file())


def keep_first_lines(path: Path, n: int) -> None:
    """Keep the first ``n`` lines of ``path`` (an append-only log of events, one a line, of
    which a resumed checkpoint had seen ``n``: the later ones are replayed); no file, or no
    more lines than that, leaves it as it is."""
    path = Path(path)
    if not path.exists():
        return
    lines = path.read_text().splitlines(keepends=True)
    if len(lines) > n:
        atomic_write_bytes(path, "".join(lines[:n]).encode())


def atomic_pickle(path: Path, obj: Any) -> None:
    atomic_write_bytes(path, pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return "nan" if math.isnan(value) else repr(value)
    return str(value)


class CsvLog:
    """Append-only CSV with a fixed header; each row is flushed as one write.

    An existing file written with other columns (an older or newer version's) is rewritten
    once under ``columns`` followed by the file's columns that ``columns`` lacks: its rows
    keep every value, a column it did not have reads ``nan``."""

    def __init__(self, path: Path, columns: list[str]):
        self.path = Path(path)
        self.columns = list(columns)
        if not self.path.exists() or self.path.stat().st_size == 0:
            atomic_write_bytes(self.path, (",".join(self.columns) + "\n").encode())
            return
        lines = self.path.read_text().split("\n")
        header = next(csv.reader(io.StringIO(lines[0])), [])
        if header == self.columns:
            return
        self.columns += [c for c in header if c not in self.columns]
        out = [",".join(self.columns)]
        for line in lines[1:]:
            cells = next(csv.reader(io.StringIO(line)), [])
            if len(cells) == len(header):  # a torn or foreign line is left to repair()
                row = dict(zip(header, cells, strict=True))
                out.append(",".join(row.get(c, "nan") for c in self.columns))
        atomic_write_bytes(self.path, ("\n".join(out) + "\n").encode())

    def append(self, row: dict[str, Any]) -> None:
        line = ",".join(_fmt(row.get(c, float("nan"))) for c in self.columns) + "\n"
        with open(self.path, "a") as f:
            f.write(line)
            f.flush()

    def repair(self, max_step: int) -> None:
        """Keep the header and the well-formed rows with strictly increasing ``step`` up to
        ``max_step``; drop a torn last line and rows written after the checkpoint."""
        text = self.path.read_text() if self.path.exists() else ""
        lines = text.split("\n")
        kept = [",".join(self.columns)]
        last = -1
        for line in lines[1:]:
            cells = next(csv.reader(io.StringIO(line)), [])
            if len(cells) != len(self.columns):
                continue
            try:
                step = int(cells[0])
                [float(c) for c in cells[1:]]
            except ValueError:
                continue
            if last < step <= max_step:
                kept.append(line)
                last = step
        atomic_write_bytes(self.path, ("\n".join(kept) + "\n").encode())


def read_csv(path: Path) -> list[dict[str, float]]:
    with open(path) as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]
