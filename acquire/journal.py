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

from core.errors import UserError
from core.fileio import append_jsonl_durable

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
            _check_fields(rec)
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


def _check_fields(rec: dict) -> None:
    """The fields the integrity checks compare against (size, sha256, exposure), where present."""
    import math
    import re

    b = rec.get("bytes")
    if b is not None and (isinstance(b, bool) or not isinstance(b, int) or b < 0):
        raise ValueError(f"'bytes': expected a size >= 0, got {str(b)[:40]!r}")
    sha = rec.get("sha256")
    if sha is not None and not (isinstance(sha, str) and re.fullmatch(r"[0-9a-f]{64}", sha)):
        raise ValueError(f"'sha256': expected 64 hex digits, got {str(sha)[:40]!r}")
    for key in ("exposure_s", "exposure_s_raw"):
        v = rec.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))
                              or not (math.isfinite(float(v)) if abs(v) < 1e308 else False) or v <= 0):
            raise ValueError(f"'{key}': expected a positive number of seconds, got {str(v)[:40]!r}")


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
    """Append ``record`` as one line and fsync it (``core.fileio.append_jsonl_durable``)."""
    append_jsonl_durable(Path(folder) / JOURNAL_FILE, record)
