"""One capture engine for every rig: executes a plan, journals each shot, resumes where it stopped.

Guarantees (FORMATS.md, section 1): a shot is journaled (fsync) before the next step starts; a
recorded shot is never retaken or overwritten; a RAW file appears only whole (the camera writes to
a temporary name and renames); a file found on disk but not in the journal (the run died between
the rename and the journal append) is adopted after a check, not retaken.
"""
from __future__ import annotations

import datetime as _dt
import signal
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from acquire.errors import UserError
from acquire.journal import append_record, file_sha256, read_journal, repair_torn_tail
from acquire.plan import Step, expand_plan
from acquire.rig import Rig
from acquire.session import Session


@dataclass(frozen=True)
class CaptureEvent:
    """Progress: ``kind`` is step, shot, skipped or adopted; ``done``/``total`` count shots."""
    kind: str
    step: Step
    done: int
    total: int


@dataclass(frozen=True)
class CaptureResult:
    """How a run ended: ``status`` is complete, stopped or failed, with a reason."""
    status: str
    reason: str
    shots_done: int
    shots_total: int
    warnings: tuple[str, ...] = ()


def capture_status(session: Session) -> tuple[list[str], list[str]]:
    """(done, missing) shot files of a session, from its journal."""
    done = read_journal(session.folder).done_files()
    files = [s.file for s in session.shots]
    return [f for f in files if f in done], [f for f in files if f not in done]


class _Stopper:
    """Ctrl-C asks the engine to stop between steps (a second Ctrl-C interrupts at once)."""

    def __init__(self, stop: threading.Event | None):
        self.event = stop or threading.Event()
        self._old = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.getsignal(signal.SIGINT)

            def handler(signum, frame):
                if self.event.is_set():
                    raise KeyboardInterrupt
                self.event.set()
            signal.signal(signal.SIGINT, handler)
        return self

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


def _apply_state(rig: Rig, step: Step, session: Session) -> None:
    p = step.params
    if step.action == "place_sphere":
        s = session.sphere(p["sphere"])
        rig.operator.request("place_sphere", f"place sphere {s.id} ({s.radius_mm:g} mm) on the turntable",
                             sphere=s.id)
    elif step.action == "set_polarization":
        rig.operator.request("set_polarization", f"set the lens polarizer to {p['polarization']}",
                             polarization=p["polarization"])
    elif step.action == "turn_table":
        if rig.turntable is not None:
            rig.turntable.move_to(p["angle_deg"])
        else:
            rig.operator.request("turn_table", f"turn the sphere to {p['angle_deg']:g} deg", angle_deg=p["angle_deg"])
    elif step.action == "light":
        if rig.light is not None:
            rig.light.set_output(on=p["on"], intensity=1.0)
        else:
            rig.operator.request("light", f"switch the light {'on' if p['on'] else 'off'}", on=p["on"])
    else:
        raise ValueError(f"step.action: unknown action {step.action!r}")


def _check_raw(path: Path) -> bool:
    import rawpy
    try:
        with rawpy.imread(str(path)) as raw:
            raw.raw_image_visible.shape
        return True
    except (rawpy.LibRawError, OSError):
        return False


def run_capture(rig: Rig, session: Session, *, progress: Callable[[CaptureEvent], None] | None = None,
                stop: threading.Event | None = None) -> CaptureResult:
    """Execute every missing shot of ``session`` on ``rig``.

    State steps (place a sphere, turn the table, ...) are replayed up to each missing capture, so a
    resumed run brings the rig to the right state before its first new shot.
    """
    folder = session.folder
    repair_torn_tail(folder)
    journal = read_journal(folder)
    done = journal.done_files()
    steps = expand_plan(session)
    total = sum(1 for s in steps if s.action == "capture")
    count = sum(1 for s in session.shots if s.file in done)
    warnings = list(journal.warnings)
    pending: dict[str, Step] = {}
    emit = progress or (lambda ev: None)
    with _Stopper(stop) as stopper:
        for step in steps:
            if stopper.event.is_set():
                return CaptureResult("stopped", "stopped by the user between steps", count, total, tuple(warnings))
            if step.action != "capture":
                pending[step.action] = step
                continue
            shot = step.shot
            if shot.file in done:
                emit(CaptureEvent("skipped", step, count, total))
                continue
            dest = session.shot_path(shot)
            if dest.exists():
                if not _check_raw(dest):
                    raise UserError(str(dest), "exists but is not in the journal and is not a readable RAW file",
                                    hint="move it away; acquire never overwrites a file")
                kind = "adopted"
                warnings.append(f"{dest}: found on disk but not in the journal; adopted, not retaken")
            else:
                for s in pending.values():
                    _apply_state(rig, s, session)
                    emit(CaptureEvent("step", s, count, total))
                pending.clear()
                dest.parent.mkdir(parents=True, exist_ok=True)
                rig.camera.capture(dest, exposure_s=shot.exposure_s or 1.0)
                if not dest.is_file():
                    raise UserError(f"camera {rig.camera.name}", f"reported a capture but {dest} is not there")
                kind = "shot"
            append_record(folder, {"file": shot.file, "sphere": shot.sphere, "kind": shot.kind,
                                   "polarization": shot.polarization, "exposure_s": shot.exposure_s,
                                   "turntable_deg": shot.turntable_deg, "bytes": dest.stat().st_size,
                                   "sha256": file_sha256(dest), "camera": rig.camera.name,
                                   "time": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                                   "status": kind})
            done.add(shot.file)
            count += 1
            emit(CaptureEvent(kind, step, count, total))
    return CaptureResult("complete", "every planned shot is recorded", count, total, tuple(warnings))
