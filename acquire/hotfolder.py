"""A camera run by the technician's tethering software, which saves each photo into a folder.

:class:`HotFolderCamera` satisfies :class:`acquire.rig.Camera`. :meth:`~HotFolderCamera.capture`
watches the folder for a file that was not there when it started, waits until the file has stopped
changing, checks that LibRaw reads it as a RAW, and moves it to ``dest`` (copied beside ``dest``
under a temporary name, fsynced, renamed; then removed from the hot folder).

Rules, in order:

- Hidden files (``.name``), temporary downloads (``.tmp``, ``.part``, ``.crdownload``, ``~``) and
  sidecars (``.xmp``, ``.thm``) are ignored; so is every file present when the capture started.
- A file is complete when its size (> 0) and modification time have not changed for ``settle_s``,
  and nothing else new is still changing (a RAW+JPEG pair is judged as a pair).
- Exactly one new complete RAW is taken. A RAW that LibRaw finds truncated is waited for (it may
  still be arriving); at the timeout it is reported. Two new RAWs are an error (which one?).
- A new complete file that is not a RAW, with no RAW beside it, is refused with a clear error and
  left where it is; nothing in the hot folder is ever deleted except the RAW that was moved.
- Nothing within ``timeout_s``: a clear error.

The camera's exposure is set by the technician (or the tethering software), not by this class:
``exposure_s`` is handed to ``on_waiting`` so it can be shown to them.
"""
from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from core.errors import UserError
from core.fileio import atomic_path

__all__ = ["HotFolderCamera", "IGNORED_SUFFIXES"]

#: Files with these endings are never taken (temporary downloads, sidecars).
IGNORED_SUFFIXES = (".tmp", ".part", ".partial", ".crdownload", ".download", "~", ".xmp", ".thm")


@dataclass
class _Seen:
    signature: tuple[int, int]   # (size, mtime_ns)
    since: float                 # when it last changed (monotonic)
    verdict: str | None = None   # "raw" | "not_raw" | "incomplete", for this signature
    detail: str = ""


class HotFolderCamera:
    """Takes the next RAW that the tethering software saves into ``folder``.

    Parameters
    ----------
    folder : path
        The hot folder; it must exist.
    timeout_s : float
        How long :meth:`capture` waits for a new complete RAW.
    settle_s : float
        How long a file's size and mtime must stay unchanged before it counts as complete.
        Longer than the longest pause of the software writing it.
    poll_s : float, optional
        Interval between looks at the folder; default ``settle_s / 5`` (0.01 to 0.2 s).
    on_waiting : callable, optional
        Called as ``on_waiting(exposure_s)`` once the folder is watched, i.e. when the shutter may
        be pressed (to prompt the technician, or to trigger the tethering software).
    name : str, optional
        For messages; default ``hot-folder camera (<folder>)``.
    """

    def __init__(self, folder: str | os.PathLike, *, timeout_s: float = 60.0, settle_s: float = 1.0,
                 poll_s: float | None = None, on_waiting: Callable[[float], None] | None = None,
                 name: str | None = None):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise UserError(f"hot folder {self.folder}", "not an existing folder",
                            "create it, or point the tethering software and --hot-folder at the same folder")
        if not timeout_s > 0 or not settle_s >= 0:
            raise ValueError(f"timeout_s must be > 0 and settle_s >= 0, got {timeout_s!r}, {settle_s!r}")
        self.timeout_s = float(timeout_s)
        self.settle_s = float(settle_s)
        self.poll_s = float(poll_s) if poll_s is not None else min(max(settle_s / 5, 0.01), 0.2)
        self.on_waiting = on_waiting
        self.name = name or f"hot-folder camera ({self.folder})"

    def capture(self, dest: Path, *, exposure_s: float) -> Path:
        """Wait for the next RAW in the hot folder and move it to ``dest``; return ``dest``.

        Raises
        ------
        UserError
            On timeout, for a new file that is not a RAW (left in place), for two new RAWs.
        """
        dest = Path(dest)
        before = self._listing()
        if self.on_waiting is not None:
            self.on_waiting(exposure_s)
        deadline = time.monotonic() + self.timeout_s
        seen: dict[str, _Seen] = {}
        while True:
            now = time.monotonic()
            current = {name: sig for name, sig in self._listing().items() if before.get(name) != sig}
            for name in list(seen):
                if name not in current:
                    del seen[name]
            for name, sig in current.items():
                entry = seen.get(name)
                if entry is None or entry.signature != sig:
                    seen[name] = _Seen(sig, now)
            settled = bool(seen) and all(now - e.since >= self.settle_s and e.signature[0] > 0
                                         for e in seen.values())
            if settled:
                for name, entry in sorted(seen.items()):
                    if entry.verdict is None:
                        entry.verdict, entry.detail = self._judge(self.folder / name)
                raws = sorted(name for name, e in seen.items() if e.verdict == "raw")
                if len(raws) == 1:
                    return self._move(self.folder / raws[0], dest)
                if len(raws) > 1:
                    raise UserError(f"hot folder {self.folder}", f"{len(raws)} new RAW files appeared for one "
                                    f"shot: {', '.join(raws)}; left them in place",
                                    "move the extra ones away and capture again")
                if not any(e.verdict == "incomplete" for e in seen.values()):
                    name = sorted(seen)[0]
                    raise UserError(self.folder / name, f"not a RAW file that LibRaw can read ({seen[name].detail}); "
                                                        "left it in place",
                                    "set the camera to save RAW (or RAW+JPEG) and capture again")
            if now >= deadline:
                raise self._timeout(seen, now)
            time.sleep(self.poll_s)

    def close(self) -> None:
        pass

    # -- internals ------------------------------------------------------------------------------
    def _listing(self) -> dict[str, tuple[int, int]]:
        listing = {}
        try:
            entries = list(os.scandir(self.folder))
        except OSError as exc:
            raise UserError(f"hot folder {self.folder}", f"cannot be read ({exc.strerror})") from None
        for entry in entries:
            name = entry.name
            if name.startswith(".") or name.lower().endswith(IGNORED_SUFFIXES):
                continue
            try:
                if not entry.is_file():
                    continue
                st = entry.stat()
            except OSError:  # vanished meanwhile
                continue
            listing[name] = (st.st_size, st.st_mtime_ns)
        return listing

    @staticmethod
    def _judge(path: Path) -> tuple[str, str]:
        import rawpy  # heavy: imported where used

        try:
            with rawpy.imread(str(path)) as raw:
                raw.raw_image_visible.shape  # unpacks: a truncated file fails here
        except rawpy.LibRawFileUnsupportedError as exc:
            return "not_raw", _libraw_text(exc)
        except (rawpy.LibRawError, OSError) as exc:
            return "incomplete", _libraw_text(exc)
        return "raw", ""

    def _move(self, src: Path, dest: Path) -> Path:
        size = src.stat().st_size
        with atomic_path(dest) as tmp:
            shutil.copyfile(src, tmp)
            if tmp.stat().st_size != size:
                raise UserError(src, f"changed while being moved ({size} bytes, copy has {tmp.stat().st_size}); "
                                     "left it in place", "capture again")
        try:
            src.unlink()
        except OSError:  # a read-only share: the copy is safe, the original is now an old file
            pass
        return dest

    def _timeout(self, seen: dict[str, _Seen], now: float) -> UserError:
        where = f"hot folder {self.folder}"
        incomplete = sorted(n for n, e in seen.items() if e.verdict == "incomplete")
        growing = sorted(n for n, e in seen.items() if now - e.since < self.settle_s or e.signature[0] == 0)
        if growing:
            return UserError(where, f"{', '.join(growing)} still being written after {self.timeout_s} s",
                             "check the tethering software and the disk; capture again")
        if incomplete:
            name = incomplete[0]
            return UserError(self.folder / name, f"RAW still incomplete or damaged after {self.timeout_s} s "
                                                 f"({seen[name].detail}); left it in place", "capture again")
        return UserError(where, f"no new file within {self.timeout_s} s",
                         "check that the tethering software saves into this folder and that the camera fired")


def _libraw_text(exc: BaseException) -> str:
    text = exc.args[0] if exc.args else type(exc).__name__
    if isinstance(text, bytes):
        text = text.decode("utf-8", "replace")
    return f"LibRaw: {text}" if not isinstance(exc, OSError) else str(exc)
