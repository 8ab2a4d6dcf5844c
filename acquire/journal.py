"""The capture journal, ``SESSION/journal.jsonl``: one JSON object per completed shot, append-only.

Each line is written with one ``write`` and fsynced before the next step starts, so a line counts
only when it ends with a newline. An unterminated last line (the process was killed or the power
failed while appending) is ignored with a warning and cut off before the next append; anything
else malformed is an error naming the line. A file recorded twice (which the engine never does)
keeps its first record, with a warning.

A record holds at least ``file`` (relative to the session folder), ``sha256`` and ``bytes`` of the
file as it was renamed into place, and ``status`` (``shot``: taken by this software; ``adopted``:
found whole on disk after a crash between the rename and the append). The engine adds what it
knows about the shot (``acquire.engine``).
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

from acquire.errors import UserError
from acquire.fileio import append_jsonl_durable

JOURNAL_FILE = "journal.jsonl"


@dataclass(frozen=True)
class JournalState:
    records: tuple[dict, ...]
    warnings: tuple[str, ...]

    def done_files(self) -> set[str]:
        return {r["file"] for r in self.records}

    def record(self, file: str) -> dict | None:
        for r in self.records:
            if r["file"] == file:
                return r
        return None


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_journal(folder: Path) -> JournalState:
    """Read ``folder/journal.jsonl`` (absent: no records).

    Raises
    ------
    UserError
        For a complete line that is not a JSON object with a ``file`` key.
    """
    path = Path(folder) / JOURNAL_FILE
    if not path.exists():
        return JournalState((), ())
    text = path.read_bytes().decode("utf-8", errors="replace")
    body, newline, tail = text.rpartition("\n")
    lines = body.split("\n") if newline else []
    records, warnings, seen = [], [], set()
    for i, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            if not isinstance(rec, dict) or not isinstance(rec.get("file"), str):
                raise ValueError("expected an object with a 'file' key")
        except ValueError as exc:
            raise UserError(str(path), f"line {i}: not a journal record ({exc})",
                            hint="the journal is append-only; restore it from backup or remove the bad line") from None
        if rec["file"] in seen:
            warnings.append(f"{path}: line {i} records {rec['file']} a second time; the first record is kept")
            continue
        seen.add(rec["file"])
        records.append(rec)
    if tail.strip("\x00 \t\r"):
        warnings.append(f"{path}: line {len(lines) + 1} is incomplete (interrupted write); ignored")
    return JournalState(tuple(records), tuple(warnings))


def repair_torn_tail(folder: Path) -> bool:
    """Cut an unterminated last line so the next append starts on a fresh line; True if one was cut."""
    path = Path(folder) / JOURNAL_FILE
    if not path.exists():
        return False
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        cut = data.rfind(b"\n") + 1
        with open(path, "r+b") as fh:
            fh.truncate(cut)
            fh.flush()
            os.fsync(fh.fileno())
        return True
    return False


def append_record(folder: Path, record: dict) -> None:
    """Append ``record`` as one line and fsync it (``acquire.fileio.append_jsonl_durable``)."""
    append_jsonl_durable(Path(folder) / JOURNAL_FILE, record)
