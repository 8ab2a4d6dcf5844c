"""Regenerate fixtures/sample_session with the simulated rig (the only way that fixture is made).

    .venv/bin/python tools/make_sample_session.py

It prints what changed (files added, removed, or with another sha256) against the fixture before.
"""
from __future__ import annotations

import hashlib
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from acquire.engine import run_capture  # noqa: E402
from acquire.plan import plan_session  # noqa: E402
from acquire.session import read_session, write_session  # noqa: E402
from acquire.sim.rig import SimConfig, make_sim_rig  # noqa: E402

TARGET = ROOT / "fixtures" / "sample_session"


def digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def main() -> int:
    before = digests(TARGET) if TARGET.exists() else {}
    tmp = TARGET.with_name("sample_session.new")
    shutil.rmtree(tmp, ignore_errors=True)
    session = plan_session(tmp, name="sample-paraffin-sim", darks=1)
    write_session(session)
    session = read_session(tmp)
    rig = make_sim_rig(session, SimConfig(width_px=640, seed=2026))
    result = run_capture(rig, session)
    assert result.status == "complete", result
    (tmp / "journal.jsonl").unlink()          # the journal holds times; the fixture must be reproducible
    after = digests(tmp)
    shutil.rmtree(TARGET, ignore_errors=True)
    tmp.rename(TARGET)
    changed = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
    print(f"{TARGET}: {len(after)} files; changed: {', '.join(changed) if changed else 'nothing'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
