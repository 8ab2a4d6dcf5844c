"""One capture engine for every rig: executes a plan, journals each shot, resumes where it stopped.

Guarantees (docs/FORMATS.md, section 1):

- a shot is journaled (one line, fsynced) before the next step starts, and only once its file is
  whole at its planned name and LibRaw reads it: nothing is recorded as done that is not on disk;
- a recorded shot is never retaken or overwritten;
- a RAW file appears only whole (the camera writes to a temporary name and renames); temporaries
  left by a killed run (``.NAME.part-XXXX.dng`` beside a planned file) are removed by the next run;
- a file found at a planned name but not in the journal (the run died between the rename and the
  journal append) is adopted after a check that LibRaw reads it, not retaken;
- the state steps (home, place a sphere, turn the table, move the light, ...) are replayed up to
  each missing capture, so a resumed run brings the rig to the right state before its first new shot;
- Ctrl-C stops between steps (a second Ctrl-C interrupts the step in progress; at a prompt of the
  technician the first one stops at once); every run ends with a :class:`CaptureResult`: complete,
  stopped or failed, with a reason. Device, camera and disk errors end the run as ``failed``;
  they are not raised.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import errno as _errno
import math
import os
import signal
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from core.errors import UserError
from acquire.journal import JOURNAL_FILE, append_record, file_sha256, read_journal, repair_torn_tail
from acquire.plan import Step, expand_plan, light_angle_from_direction, shot_light_direction
from acquire.rig import Rig, StopRequested
from acquire.session import SESSION_FILE, Session

#: Files beside the session file that are written atomically (their temporaries are tidied too).
SESSION_FILES = (SESSION_FILE, "simulation.json", "truth.json", "rig.json")

#: A RAW whose recorded exposure differs from the plan's by more than this (in stops) gets a warning.
EXPOSURE_TOLERANCE_STOPS = 1 / 6


@dataclass(frozen=True)
class CaptureEvent:
    """Progress. ``kind``: ``step`` (a state step was carried out; ``detail`` says what the device
    reports, empty for a prompt), ``shot``, ``adopted``, ``skipped`` (recorded before), ``tidied``
    (a leftover temporary was removed; ``detail`` names it) or ``warning`` (``detail``).
    ``done``/``total`` count shots."""
    kind: str
    step: Step | None
    done: int
    total: int
    detail: str = ""


@dataclass(frozen=True)
class CaptureResult:
    """How a run ended: ``status`` is complete, stopped or failed, with a reason (for failed, the
    error's message, which names the device, file or command); ``error`` is that error."""
    status: str
    reason: str
    shots_done: int
    shots_total: int
    warnings: tuple[str, ...] = ()
    error: UserError | None = None


@dataclass(frozen=True)
class SessionProgress:
    """What ``acquire status`` shows: recorded and missing shot files (plan order) and warnings."""
    done: tuple[str, ...]
    missing: tuple[str, ...]
    warnings: tuple[str, ...]


def capture_status(session: Session) -> tuple[list[str], list[str]]:
    """(done, missing) shot files of a session, from its journal."""
    done = read_journal(session.folder).done_files()
    files = [s.file for s in session.shots]
    return [f for f in files if f in done], [f for f in files if f not in done]


def leftover_temporaries(session: Session) -> list[Path]:
    """Temporaries of whole-or-nothing writes (``.NAME.part-XXXX.EXT``) beside planned or session files."""
    targets: dict[Path, set[tuple[str, str]]] = {}
    planned = set()
    for shot in session.shots:
        p = session.shot_path(shot)
        planned.add(p)
        targets.setdefault(p.parent, set()).add((p.stem, p.suffix))
    for name in SESSION_FILES:
        p = (session.folder / name).resolve()
        targets.setdefault(p.parent, set()).add((p.stem, p.suffix))
    found = []
    for folder, names in targets.items():
        try:
            entries = list(os.scandir(folder))
        except OSError:
            continue
        for entry in entries:
            n = entry.name
            if not n.startswith(".") or ".part-" not in n:
                continue
            path = folder / n
            if path in planned or not entry.is_file(follow_symlinks=False):
                continue
            if any(n.startswith(f".{stem}.part-") and n.endswith(suffix) for stem, suffix in names):
                found.append(path)
    return sorted(found)


def leftover_calibrations(folder: Path, name: str = "calib") -> list[Path]:
    """Folders a killed ``calibrate`` left beside ``folder/calib`` (``calib.tmp-*`` while it wrote,
    ``.calib.old-*`` between its two renames; ``calibrate.outputs.output_set`` names them)."""
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return []
    return sorted(Path(folder) / e.name for e in entries if e.is_dir(follow_symlinks=False)
                  and (e.name.startswith(f"{name}.tmp-") or e.name.startswith(f".{name}.old-")))


def session_progress(session: Session) -> SessionProgress:
    """Recorded and missing shots, with every warning a person should see before calibrating.

    Checks (cheap, no RAW decoding): journal warnings; recorded files missing on disk or of another
    size than recorded; files on disk at a planned name but not recorded (the next run checks and
    adopts them); the journal's per-shot warnings; leftover temporaries.
    """
    journal = read_journal(session.folder)
    warnings = list(journal.warnings)
    planned = {s.file for s in session.shots}
    for rec in journal.records:
        f = rec["file"]
        if f not in planned:
            warnings.append(f"{f}: recorded in the journal but not in the plan ({session.path})")
            continue
        path = session.folder / f
        if not path.is_file():
            warnings.append(f"{f}: recorded but missing on disk; restore it from backup (acquire never retakes it)")
        elif isinstance(rec.get("bytes"), int) and path.stat().st_size != rec["bytes"]:
            warnings.append(f"{f}: {path.stat().st_size} bytes on disk, {rec['bytes']} when recorded; "
                            "restore it from backup")
        for w in rec.get("warnings") or ():
            warnings.append(f"{f}: {w}")
    done_files = journal.done_files()
    for shot in session.shots:
        if shot.file not in done_files and session.shot_path(shot).exists():
            warnings.append(f"{shot.file}: on disk but not in the journal; the next 'acquire run' checks it and "
                            "adopts it if LibRaw reads it")
    for tmp in leftover_temporaries(session):
        warnings.append(f"{tmp}: leftover temporary of an interrupted write; the next 'acquire run' removes it")
    for tmp in leftover_calibrations(session.folder):
        warnings.append(f"{tmp}: leftover of an interrupted calibrate; the next 'calibrate' removes it")
    files = [s.file for s in session.shots]
    return SessionProgress(done=tuple(f for f in files if f in done_files),
                           missing=tuple(f for f in files if f not in done_files), warnings=tuple(warnings))


def verify_recorded(session: Session) -> tuple[list[str], list[str]]:
    """The recorded shots that are on disk and whole (size and sha256 as the journal recorded them),
    and a line for each that is not: what a run's final message counts, not what was journaled."""
    journal = read_journal(session.folder)
    valid, problems = [], []
    for shot in session.shots:
        rec = journal.record(shot.file)
        if rec is None:
            continue
        path = session.shot_path(shot)
        if not path.is_file():
            problems.append(f"{shot.file}: recorded but missing on disk; restore it from backup "
                            "(acquire never retakes a recorded shot)")
            continue
        size = path.stat().st_size
        if isinstance(rec.get("bytes"), int) and size != rec["bytes"]:
            problems.append(f"{shot.file}: {size} bytes on disk, {rec['bytes']} when recorded; restore it from backup")
            continue
        if isinstance(rec.get("sha256"), str) and file_sha256(path) != rec["sha256"]:
            problems.append(f"{shot.file}: its sha256 differs from the one recorded at capture (the file was changed); "
                            "restore it from backup")
            continue
        valid.append(shot.file)
    return valid, problems


@contextlib.contextmanager
def session_lock(folder: Path, *, what: str = "acquire run"):
    """Hold an exclusive flock on the session folder itself for one run (no lock file; the kernel
    releases it when the process ends, SIGKILL included).

    Two runs on one session would both take the missing shots, and the second rename would replace
    a file the first had recorded. ``acquire run`` takes it before its first write (simulation.json,
    truth.json, rig.json) and hands the run to :func:`run_capture` with ``lock_held=True``. Where
    the filesystem cannot lock (some network shares) the run goes on unlocked.

    Raises
    ------
    UserError
        When another process (or another holder in this one) holds the lock.
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: no lock
        yield
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno in (_errno.EWOULDBLOCK, _errno.EAGAIN):
                raise UserError(str(folder), f"another '{what}' is using this session",
                                "wait for it to finish, or stop it (Ctrl-C) first") from None
        yield
    finally:
        os.close(fd)


class _StopAtPrompt(Exception):
    pass


class _Stopper:
    """Ctrl-C asks the engine to stop between steps (a second Ctrl-C interrupts at once).

    While the technician is prompted (:meth:`prompting`), the first Ctrl-C stops at once: nothing
    is in progress then.
    """

    def __init__(self, stop: threading.Event | None):
        self.event = stop or threading.Event()
        self._old = None
        self._at_prompt = False

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.getsignal(signal.SIGINT)

            def handler(signum, frame):
                if self.event.is_set() or self._at_prompt:
                    self.event.set()
                    raise KeyboardInterrupt
                self.event.set()
                with contextlib.suppress(OSError):
                    os.write(2, b"\nstopping after this step (Ctrl-C again to abort it now; "
                                b"recorded shots are kept)\n")
            signal.signal(signal.SIGINT, handler)
        return self

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)

    @contextlib.contextmanager
    def prompting(self):
        self._at_prompt = True
        try:
            yield
        except KeyboardInterrupt:
            raise _StopAtPrompt from None
        finally:
            self._at_prompt = False


def _fmt_deg(value: float) -> str:
    return f"{value:g}"


def _direction_text(d) -> str:
    return "[" + ", ".join(f"{v:.3f}" for v in d) + "]"


def move_light_text(step: Step) -> str:
    """The technician's prompt for a ``move_light`` step."""
    angle = step.params.get("light_angle_deg")
    if angle is None:
        return (f"move the light so that it shines from {_direction_text(step.params['light_direction'])} "
                "(unit vector sphere -> light, camera coordinates)")
    side = "left" if angle > 0 else "right" if angle < 0 else "beside the camera"
    where = f"on the camera's {side}" if angle else side
    return f"move the light to {_fmt_deg(abs(angle))} deg from the camera axis ({where})"


class _Runner:
    def __init__(self, rig: Rig, session: Session, stopper: _Stopper, emit):
        self.rig = rig
        self.session = session
        self.stopper = stopper
        self.emit = emit
        self.reached: dict[str, float] = {}

    def ask(self, action: str, text: str, **params) -> None:
        with self.stopper.prompting():
            self.rig.operator.request(action, text, **params)

    def apply(self, step: Step) -> str | None:
        """Carry out a state step; return what a device reports (None: nothing was done)."""
        rig, p = self.rig, step.params
        if step.action == "home_turntable":
            if rig.turntable is None:
                return None
            rig.turntable.home()
            self.reached["turntable_deg"] = pos = rig.turntable.position()
            return f"{rig.turntable.name}: homed, at {pos:.3f} deg"
        if step.action == "home_light_arm":
            if rig.light_arm is None:
                return None
            rig.light_arm.home()
            pos = rig.light_arm.position()
            self.reached["light_angle_deg"] = pos + rig.light_arm_zero_deg
            return f"{rig.light_arm.name}: homed, at {pos:.3f} deg (light angle {pos + rig.light_arm_zero_deg:g} deg)"
        if step.action == "place_sphere":
            if p.get("diffuser"):
                self.ask("place_sphere", "take the sample away and put the white diffuser over the lens, lit "
                         "evenly by the light (a flat-field shot: focus and aperture as for the spheres)",
                         sphere=None, diffuser=True)
                return ""
            if any(t.id == p["sphere"] for t in self.session.tiles):
                t = self.session.tile(p["sphere"])
                self.ask("place_sphere", f"place tile {t.id} ({t.size_mm:g} mm square) on the turntable, its face "
                         "towards the camera at 0 deg, centred on the axis", sphere=t.id)
                return ""
            s = self.session.sphere(p["sphere"])
            self.ask("place_sphere", f"place sphere {s.id} ({s.radius_mm:g} mm) on the turntable", sphere=s.id)
            return ""
        if step.action == "set_polarization":
            self.ask("set_polarization", f"set the lens polarizer to {p['polarization']}",
                     polarization=p["polarization"])
            return ""
        if step.action == "turn_table":
            if rig.turntable is not None:
                self.reached["turntable_deg"] = reached = rig.turntable.move_to(p["angle_deg"])
                return f"{rig.turntable.name}: at {reached:.3f} deg"
            self.ask("turn_table", f"turn the sphere to {_fmt_deg(p['angle_deg'])} deg", angle_deg=p["angle_deg"])
            return ""
        if step.action == "move_light":
            angle = p.get("light_angle_deg")
            if rig.light_arm is not None:
                if angle is None:  # pragma: no cover - refused before the run starts
                    raise UserError(rig.light_arm.name, "cannot move the light out of the x-z plane")
                reached = rig.light_arm.move_to(angle - rig.light_arm_zero_deg)
                self.reached["light_angle_deg"] = reached + rig.light_arm_zero_deg
                return f"{rig.light_arm.name}: at {reached:.3f} deg (light angle {angle:g} deg)"
            self.ask("move_light", move_light_text(step), light_direction=p["light_direction"], light_angle_deg=angle)
            return ""
        if step.action == "light":
            if rig.light is not None:
                on, intensity = rig.light.set_output(on=p["on"], intensity=1.0)
                return f"{rig.light.name}: {'on' if on else 'off'} at {intensity:.3f}"
            self.ask("light", f"switch the light {'on' if p['on'] else 'off'}", on=p["on"])
            return ""
        raise ValueError(f"step.action: unknown action {step.action!r}")


def _raw_facts(path: Path) -> tuple[dict | None, str]:
    """({"exposure_s_raw": float | None}, "") if LibRaw reads ``path`` whole, else (None, why)."""
    import rawpy  # heavy: imported where used

    try:
        with rawpy.imread(str(path)) as raw:
            raw.raw_image_visible.shape  # unpacks: a truncated file fails here
            shutter = float(raw.other.shutter_speed)
    except (rawpy.LibRawError, OSError) as exc:
        text = exc.args[0] if exc.args else type(exc).__name__
        if isinstance(text, bytes):
            text = text.decode("utf-8", "replace")
        return None, str(text)
    return {"exposure_s_raw": shutter if shutter > 0 and math.isfinite(shutter) else None}, ""


def _free_bytes(folder: Path) -> int | None:
    try:
        st = os.statvfs(folder)
    except (OSError, AttributeError):
        return None
    return st.f_bavail * st.f_frsize


def _disk_error(path: Path, what: str, exc: OSError) -> UserError:
    """An OS error writing ``path`` as a message. A short write with no errno (numpy's and tifffile's
    "N requested and M written") is a full disk too."""
    hint = None
    text = exc.strerror or str(exc)
    if exc.errno in (_errno.ENOSPC, _errno.EDQUOT) or (exc.errno is None and "written" in str(exc)):
        free = _free_bytes(path.parent)
        detail = [] if free is None else [f"{free / 1e6:.1f} MB free"]
        if exc.errno is None:
            detail.append(str(exc))
        text = os.strerror(_errno.ENOSPC) + (f" ({'; '.join(detail)})" if detail else "")
        hint = f"free some space on the disk of {path.parent}, then run 'acquire run' again (recorded shots are kept)"
    elif exc.errno in (_errno.EACCES, _errno.EPERM, _errno.EROFS):
        hint = "check that the session folder is writable"
    return UserError(str(path), f"{what}: {text}", hint)


def _camera_family(name: str) -> str:
    return "simulated" if "simulated" in str(name).lower() else "real"


def _preflight(rig: Rig, session: Session, steps: list[Step], done: set[str]) -> None:
    """Refuse, before anything moves, what a device would refuse in the middle of the run."""
    needed = [st for st in steps if st.action == "capture" and st.shot.file not in done]
    if not needed:
        return
    families = {_camera_family(r.get("camera", "")) for r in read_journal(session.folder).records if r.get("camera")}
    family = _camera_family(rig.camera.name)
    if families and family not in families:
        raise UserError(str(session.folder / JOURNAL_FILE),
                        f"the recorded shots were taken with a {families.pop()} camera; this run uses "
                        f"{rig.camera.name}. A session holds the images of one rig",
                        "pass the same --rig and --camera as before (see SESSION/rig.json), or plan a new session")
    for dev, action, key in ((rig.turntable, "turn_table", "angle_deg"), (rig.light_arm, "move_light", None)):
        if dev is None:
            continue
        lo, hi = getattr(dev, "min_deg", -math.inf), getattr(dev, "max_deg", math.inf)
        for st in steps:
            if st.action != action:
                continue
            if key is not None:
                target = st.params[key]
            else:
                angle = st.params["light_angle_deg"]
                if angle is None:
                    raise UserError(f"{session.path}", f"light_direction {_direction_text(st.params['light_direction'])} "
                                    "leaves the x-z plane; the light arm only moves in it",
                                    "plan the sweep with 'acquire plan --light-angles', or move the light by hand "
                                    "(no --light-arm)")
                target = angle - rig.light_arm_zero_deg
            if not lo <= target <= hi:
                raise UserError(dev.name, f"the plan needs {target:g} deg, outside the range {lo:g}..{hi:g} deg; "
                                "refused before the run", "check the angles in the plan")


def run_capture(rig: Rig, session: Session, *, progress: Callable[[CaptureEvent], None] | None = None,
                stop: threading.Event | None = None, lock_held: bool = False) -> CaptureResult:
    """Execute every missing shot of ``session`` on ``rig`` (module docstring for the guarantees).

    Parameters
    ----------
    progress : callable, optional
        Called with a :class:`CaptureEvent` after every step.
    stop : threading.Event, optional
        Set it to stop between steps (Ctrl-C sets it too when run in the main thread).
    lock_held : bool
        The caller holds :func:`session_lock` already (taken before its own first write).

    Returns
    -------
    CaptureResult
        ``failed`` for any :class:`UserError` (device, camera, operator, a file at a planned name
        that is not a RAW, the journal) and any OS error writing the session (a full disk); the
        error's message is the reason.
    """
    emit = progress or (lambda ev: None)
    warnings: list[str] = []
    count, total = 0, len(session.shots)

    def warn(text: str) -> None:
        warnings.append(text)
        emit(CaptureEvent("warning", None, count, total, text))

    def end(status: str, reason: str, error: UserError | None = None) -> CaptureResult:
        return CaptureResult(status, reason, count, total, tuple(warnings), error)

    folder = session.folder
    with _Stopper(stop) as stopper, contextlib.ExitStack() as held:
        try:
            if not lock_held:
                held.enter_context(session_lock(folder))
            if repair_torn_tail(folder):
                warn(f"{folder / JOURNAL_FILE}: cut an incomplete last line (interrupted write)")
            journal = read_journal(folder)
            for w in journal.warnings:
                warn(w)
            done = journal.done_files()
            steps = expand_plan(session)
            count = sum(1 for s in session.shots if s.file in done)
            for tmp in leftover_temporaries(session):
                try:
                    tmp.unlink()
                except OSError as exc:
                    raise _disk_error(tmp, "cannot remove a leftover temporary", exc) from None
                emit(CaptureEvent("tidied", None, count, total, str(tmp)))
            _preflight(rig, session, steps, done)
            runner = _Runner(rig, session, stopper, emit)
            pending: dict[str, Step] = {}
            for step in steps:
                if stopper.event.is_set():
                    return end("stopped", "stopped by the user between steps")
                if step.action != "capture":
                    pending[step.action] = step
                    continue
                shot = step.shot
                if shot.file in done:
                    emit(CaptureEvent("skipped", step, count, total))
                    continue
                dest = session.shot_path(shot)
                if dest.exists():
                    facts, why = _raw_facts(dest)
                    if facts is None:
                        raise UserError(str(dest), f"exists but is not in the journal and is not a readable RAW "
                                                   f"file ({why})", hint="move it away; acquire never overwrites a file")
                    status = "adopted"
                    reached = {}
                    warn(f"{dest}: found on disk but not in the journal; adopted, not retaken")
                else:
                    for st in pending.values():
                        if stopper.event.is_set():
                            return end("stopped", "stopped by the user between steps")
                        detail = runner.apply(st)
                        if detail is not None:
                            emit(CaptureEvent("step", st, count, total, detail))
                    pending.clear()
                    if stopper.event.is_set():
                        return end("stopped", "stopped by the user between steps")
                    reached = dict(runner.reached)
                    dest.parent.mkdir(parents=True, exist_ok=True)
                    try:
                        rig.camera.capture(dest, exposure_s=shot.exposure_s or 1.0)
                    except OSError as exc:
                        raise _disk_error(dest, "cannot write the shot", exc) from None
                    if not dest.is_file():
                        raise UserError(f"camera {rig.camera.name}", f"reported a capture but {dest} is not there")
                    facts, why = _raw_facts(dest)
                    if facts is None:
                        raise UserError(str(dest), f"the camera wrote a file LibRaw cannot read ({why}); not recorded",
                                        hint="move it away, check the camera's file format, then run again")
                    status = "shot"
                record = _record(rig, session, shot, dest, facts, status, reached)
                for w in record.get("warnings", ()):
                    warn(f"{shot.file}: {w}")
                try:
                    append_record(folder, record)
                except OSError as exc:
                    raise _disk_error(folder / JOURNAL_FILE, f"cannot record {shot.file} in the journal", exc) from None
                done.add(shot.file)
                count += 1
                emit(CaptureEvent(status, step, count, total))
        except _StopAtPrompt:
            return end("stopped", "stopped by the user at a prompt")
        except StopRequested:
            return end("stopped", "stopped by the technician at a prompt")
        except UserError as exc:
            return end("failed", exc.message(), exc)
        except OSError as exc:  # writing the session folder (mkdir, a disk that fills elsewhere)
            err = _disk_error(Path(exc.filename or folder), "cannot write", exc)
            return end("failed", err.message(), err)
    return end("complete", "every planned shot is recorded")


def _record(rig: Rig, session: Session, shot, dest: Path, facts: dict, status: str, reached: dict) -> dict:
    direction = shot_light_direction(session, shot)
    angle = None if direction is None else light_angle_from_direction(direction)
    notes = []
    raw_s = facts.get("exposure_s_raw")
    if raw_s and shot.exposure_s and abs(math.log2(raw_s / shot.exposure_s)) > EXPOSURE_TOLERANCE_STOPS:
        notes.append(f"the RAW says the exposure was {raw_s:g} s, the plan {shot.exposure_s:g} s; "
                     "the calibration uses the plan's (fix the camera, or the plan's exposure_s)")
    rec = {"file": shot.file, "sphere": shot.sphere, **({"tile": shot.tile} if shot.tile else {}),
           "kind": shot.kind, "polarization": shot.polarization,
           "exposure_s": shot.exposure_s, "exposure_s_raw": raw_s, "turntable_deg": shot.turntable_deg,
           "light_direction": None if direction is None else [float(v) for v in direction],
           "light_angle_deg": angle, "bytes": dest.stat().st_size, "sha256": file_sha256(dest),
           "camera": rig.camera.name, "time": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
           "status": status}
    if shot.turntable_deg is not None and "turntable_deg" in reached and rig.turntable is not None:
        rec["turntable_deg_reached"] = reached["turntable_deg"]
    if direction is not None and "light_angle_deg" in reached and rig.light_arm is not None:
        rec["light_angle_deg_reached"] = reached["light_angle_deg"]
    if notes:
        rec["warnings"] = notes
    return rec
