"""Every shot checked against what its file says of itself and against the capture journal (IO).

A lab cannot repeat a capture, so a shot that is not what the plan says is refused before it can
give a wrong LUT without a word:

- the journal (``journal.jsonl``, where ``acquire`` wrote one) recorded each file's size and
  sha256 when it was renamed into place: a file of another size, or another content (a bit flipped
  on a card, a file copied over another), is refused; so is a shot the journal recorded with
  another exposure than session.toml now says;
- the RAW's own metadata: its ExposureTime against the shot's ``exposure_s`` (beyond the camera's
  rounding, :data:`EXPOSURE_TOLERANCE_STOPS`), one ISO across the shots (the bracket's exposure
  ratios assume one gain; the image sizes are checked where the shots meet, per sphere and dark);
- one file used by two shots is refused when session.toml is read (``acquire.session``).

``--accept-metadata-mismatch`` turns the metadata contradictions into warnings,
``--accept-changed-files`` the journal's size and sha256 ones; each waived check is also listed in
``summary.json`` under ``waived_checks``. The sha256s are computed in a thread while the shots are
decoded (hashlib releases the GIL), so they cost little wall time; :meth:`ShotChecks.finish` waits
for them.
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from pathlib import Path

from core.errors import UserError
from acquire.journal import JOURNAL_FILE, file_sha256, read_journal
from acquire.session import Session
from calibrate.rawio import shot_metadata
from calibrate.warnings import QaWarning

#: The camera's rounding of an exposure time: cameras set and record times in 1/3-stop steps and
#: round their display (1/60 s is 0.0167 or 0.0166); half a third of a stop covers both.
EXPOSURE_TOLERANCE_STOPS = 1.0 / 6.0
#: ISO values recorded by one camera at one setting agree exactly; 1/6 stop for rounded values.
ISO_TOLERANCE_STOPS = 1.0 / 6.0


@dataclass
class ShotChecks:
    """The outcome of :func:`start_shot_checks`: warnings, waived checks, and the pending sha256s."""
    warnings: list[QaWarning] = field(default_factory=list)
    waived: list[dict] = field(default_factory=list)
    _thread: threading.Thread | None = None
    _errors: list[UserError] = field(default_factory=list)
    _accept_changed: bool = False

    def finish(self) -> None:
        """Wait for the sha256s; raise the first mismatch (or record it as waived)."""
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        for err in self._errors:
            if not self._accept_changed:
                raise err
            self._waive("changed_file", err, "--accept-changed-files")
        self._errors = []

    def _waive(self, check: str, err: UserError, flag: str) -> None:
        self.waived.append({"check": check, "where": err.where, "what": err.what, "accepted_by": flag})
        self.warnings.append(QaWarning(code=check, where=err.where,
                                       message=f"{err.where}: {err.what} (accepted by {flag})"))


def start_shot_checks(session: Session, *, accept_metadata_mismatch: bool = False,
                      accept_changed_files: bool = False, hash_files: bool = True) -> ShotChecks:
    """Check every shot of ``session`` (module docstring); the sha256s run on in a thread.

    Raises
    ------
    UserError
        For the first contradiction not accepted by an option; :meth:`ShotChecks.finish` raises a
        sha256 mismatch.
    """
    checks = ShotChecks(_accept_changed=accept_changed_files)

    def metadata_problem(err: UserError) -> None:
        if not accept_metadata_mismatch:
            raise err
        checks._waive("metadata_mismatch", err, "--accept-metadata-mismatch")

    journal = read_journal(session.folder)
    to_hash = []
    for shot in session.shots:
        rec = journal.record(shot.file)
        if rec is None:
            continue
        path = session.shot_path(shot)
        where = str(path)
        size = path.stat().st_size
        recorded = rec.get("bytes")
        if isinstance(recorded, int) and not isinstance(recorded, bool) and size != recorded:
            err = UserError(where, f"{size} bytes on disk, {recorded} when {JOURNAL_FILE} recorded it: the file "
                            "was changed or cut after capture", hint="restore it from the backup or the camera card")
            if not accept_changed_files:
                raise err
            checks._waive("changed_file", err, "--accept-changed-files")
            continue
        rec_exp = rec.get("exposure_s")
        if (shot.exposure_s is not None and isinstance(rec_exp, (int, float)) and not isinstance(rec_exp, bool)
                and rec_exp > 0 and math.isfinite(rec_exp)
                and abs(math.log2(shot.exposure_s / rec_exp)) > 1e-6):
            metadata_problem(UserError(f"{session.path} shot '{shot.file}'",
                                       f"exposure_s {shot.exposure_s:g} s, but {JOURNAL_FILE} recorded {rec_exp:g} s "
                                       "at capture", hint="correct exposure_s in session.toml"))
        sha = rec.get("sha256")
        if hash_files and isinstance(sha, str):
            to_hash.append((path, sha))

    isos: dict[float, Path] = {}
    for shot in session.shots:
        path = session.shot_path(shot)
        meta = shot_metadata(path)
        if meta.exposure_s is not None and shot.exposure_s is not None:
            stops = math.log2(meta.exposure_s / shot.exposure_s)
            if abs(stops) > EXPOSURE_TOLERANCE_STOPS:
                metadata_problem(UserError(
                    str(path), f"the RAW's ExposureTime is {meta.exposure_s:g} s, session.toml's exposure_s "
                    f"{shot.exposure_s:g} s ({stops:+.2f} stops; the camera rounds within "
                    f"{EXPOSURE_TOLERANCE_STOPS:.2f})",
                    hint="correct exposure_s or the shot's file in session.toml, or pass --accept-metadata-mismatch "
                         "to use session.toml's value"))
        if meta.iso is not None:
            first = next(iter(isos.items()), None)
            isos.setdefault(meta.iso, path)
            if first is not None and abs(math.log2(meta.iso / first[0])) > ISO_TOLERANCE_STOPS:
                metadata_problem(UserError(
                    str(path), f"ISO {meta.iso:g}, but {first[1].name} was taken at ISO {first[0]:g}: the exposure "
                    "bracket assumes one gain", hint="shoot every shot at one ISO, or pass --accept-metadata-mismatch"))
    if to_hash:
        def work():
            for path, sha in to_hash:
                try:
                    got = file_sha256(path)
                except OSError as exc:
                    checks._errors.append(UserError(str(path), f"cannot read ({exc.strerror or exc})"))
                    continue
                if got != sha:
                    checks._errors.append(UserError(
                        str(path), f"sha256 {got[:12]}... differs from {sha[:12]}... that {JOURNAL_FILE} recorded at "
                        "capture: the file was changed after capture", hint="restore it from the backup or the "
                        "camera card (or pass --accept-changed-files to use it as it is)"))
        checks._thread = threading.Thread(target=work, name="sha256", daemon=True)
        checks._thread.start()
    return checks
