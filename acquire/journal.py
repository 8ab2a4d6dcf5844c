"""The capture journal, ``SESSION/journal.jsonl``: one JSON object per completed shot, append-only.

Each line is flushed and fsynced before the next step starts. A torn last line (power cut while
appending) is ignored with a warning; anything else malformed is an error naming the line.
"""
from __future__ import annotations

import hashlib
import json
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


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_journal(folder: Path) -> JournalState:
    path = Path(folder) / JOURNAL_FILE
    if not path.exists():
        return JournalState((), ())
    text = path.read_text(encoding="utf-8", errors="replace")
    lines = text.split("\n")
    records, warnings = [], []
    for i, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            if not isinstance(rec, dict) or "file" not in rec:
                raise ValueError("expected an object with a 'file' key")
        except ValueError as exc:
            last = i == len(lines) or (i == len(lines) - 1 and lines[-1] == "")
            if last and not text.endswith("\n"):
                warnings.append(f"{path}: line {i} is incomplete (interrupted write); ignored")
                continue
            raise UserError(str(path), f"line {i}: not a journal record ({exc})",
                            hint="the journal is append-only; restore it from backup or remove the bad line") from None
        records.append(rec)
    return JournalState(tuple(records), tuple(warnings))


def repair_torn_tail(folder: Path) -> None:
    """Cut an incomplete last line so the next append starts on a fresh line."""
    path = Path(folder) / JOURNAL_FILE
    if not path.exists():
        return
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        cut = data.rfind(b"\n") + 1
        with open(path, "r+b") as fh:
            fh.truncate(cut)


def append_record(folder: Path, record: dict) -> None:
    append_jsonl_durable(Path(folder) / JOURNAL_FILE, record)
