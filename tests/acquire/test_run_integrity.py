"""Issue 14, part 2: a refused ``acquire run`` changes nothing; a resumed one keeps the world it began
with; the final message counts the shots that are on disk and whole, not what was journaled."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from app.acquire_cli import main
from acquire.engine import session_lock

SMALL = ["--radii", "15", "10", "--exposures", "0.1", "--darks", "0"]
FILES = ("session.toml", "simulation.json", "truth.json", "rig.json", "journal.jsonl")


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {n: (folder / n).read_bytes() for n in FILES if (folder / n).exists()}


@pytest.fixture
def captured(tmp_path, capsys) -> Path:
    folder = tmp_path / "s"
    assert main(["plan", str(folder), *SMALL]) == 0
    assert main(["run", str(folder), "--rig", "sim", "--width", "192"]) == 0
    capsys.readouterr()
    return folder


def _forget_last_shot(folder: Path) -> str:
    """The last shot as if never taken: its journal line and its file gone."""
    j = folder / "journal.jsonl"
    lines = j.read_text().splitlines(keepends=True)
    rec = json.loads(lines[-1])
    j.write_text("".join(lines[:-1]))
    (folder / rec["file"]).unlink()
    return rec["file"]


def test_a_run_refused_by_the_lock_writes_nothing(captured, capsys):
    _forget_last_shot(captured)
    before = _snapshot(captured)
    with session_lock(captured):                       # as another process's run holds it
        rc = main(["run", str(captured), "--rig", "sim"])
    err = capsys.readouterr().err
    assert rc == 1 and "Traceback" not in err
    assert err.strip().splitlines()[0] == f"{captured}: another 'acquire run' is using this session"
    assert "shots recorded" not in err                  # no count of what it did not look at
    assert _snapshot(captured) == before


def test_a_resume_with_another_width_is_refused_and_changes_nothing(captured, capsys):
    _forget_last_shot(captured)
    before = _snapshot(captured)
    rc = main(["run", str(captured), "--width", "96"])
    err = capsys.readouterr().err
    assert rc == 1 and "Traceback" not in err
    # after the progress line that names the reused rig (stderr too), the one-line refusal
    first = next(line for line in err.strip().splitlines() if not line.startswith("rig as in the last run"))
    assert first.startswith("--width: 96 differs from 192") and "simulation.json" in first
    assert _snapshot(captured) == before
    assert json.loads((captured / "simulation.json").read_text())["width_px"] == 192
    rc = main(["run", str(captured), "--seed", "99"])
    err = capsys.readouterr().err
    assert rc == 1 and any(line.startswith("--seed: 99 differs from") for line in err.splitlines())
    assert main(["run", str(captured)]) == 0            # as before: resumes, same world
    assert "complete: 2 of 2 shots recorded" in capsys.readouterr().out


def test_the_same_width_given_again_resumes(captured, capsys):
    _forget_last_shot(captured)
    assert main(["run", str(captured), "--width", "192"]) == 0
    assert "complete: 2 of 2 shots recorded" in capsys.readouterr().out


@pytest.mark.parametrize("damage", ["deleted", "truncated", "changed"])
def test_the_final_message_counts_what_is_on_disk_and_whole(captured, capsys, damage):
    j = [json.loads(x) for x in (captured / "journal.jsonl").read_text().splitlines()]
    victim = captured / j[0]["file"]
    if damage == "deleted":
        victim.unlink()
    elif damage == "truncated":
        victim.write_bytes(victim.read_bytes()[:1000])
    else:
        data = bytearray(victim.read_bytes())
        data[len(data) // 2] ^= 0xFF
        victim.write_bytes(bytes(data))
    _forget_last_shot(captured)                         # so the run has a shot to take
    rc = main(["run", str(captured)])
    out, err = capsys.readouterr()
    assert rc == 1 and "Traceback" not in err
    assert "complete" not in out
    assert f"warning: {j[0]['file']}:" in err
    assert "1 of 2 shots recorded and whole" in err
    rc = main(["run", str(captured)])                   # nothing left to take: still not "complete"
    out, err = capsys.readouterr()
    assert rc == 1 and "nothing to do" not in out and "1 of 2 shots recorded and whole" in err
