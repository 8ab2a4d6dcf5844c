"""Issue 14: a seeded fuzz of the inputs a lab hands the commands (session.toml, journal.jsonl, DNG
bytes, lut.json): 2200 mutations, each asserting

- no traceback: the command's ``main`` returns (no exception escapes it);
- no hang: each case under 30 s (SIGALRM);
- inputs unchanged: every file of the session (and the LUTs) hashed before and after;
- a one-line refusal (exit 1: one line on stderr, besides hint and warning lines), or a result a
  changed input could legitimately give (checked per input: the shots still match their journal
  records and plan; a changed DNG is always refused while the journal has its sha256; the numbers
  read from a LUT are its EXR's whatever lut.json says).

The commands run in-process on tiny inputs (64 x 46 px DNGs, one sphere), so the 2200 cases take
about 20 s on 2 cores: ``calibrate --check-only`` (everything calibrate checks before measuring:
the session, the journal, each shot's metadata and decoding), ``acquire status`` and ``lut compare``.
A few subprocess cases check the real interpreter's stderr. ``FUZZ_SEED`` picks another seed.
"""
from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
import random
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SEED = int(os.environ.get("FUZZ_SEED", "14"))
COUNTS = {"session.toml": 700, "journal.jsonl": 500, "dng": 500, "lut.json": 500}
EXTREMES = ["1e308", "-1e308", "0", "-0", "-1", "nan", "inf", "-inf", "NaN", "Infinity", "1" + "0" * 400,
            "1e-320", "3.5", "65505", '"x"', "true", "[]", "{}", "[1e308, 0, 0]", "2"]
HOSTILE = ['"<script>"', '"a\\"b"', '"raw/../../etc/passwd"', '"/abs/path.dng"', '""', '"raw/r30_cross_50ms.dng"',
           '"\\u0000"', '"' + "x" * 300 + '"']


# --------------------------------------------------------------------------- mutators
def mutate_bytes(rng: random.Random, data: bytes, *, header: int = 512) -> bytes:
    out = bytearray(data)
    for _ in range(rng.randint(1, 3)):
        n = len(out)
        if not n:
            out += bytes([rng.randrange(256)])
            continue
        at = rng.randrange(min(n, header)) if rng.random() < 0.5 else rng.randrange(n)
        op = rng.randrange(7)
        if op == 0:
            out[at] ^= 1 << rng.randrange(8)
        elif op == 1:
            k = rng.randint(1, 64)
            out[at:at + k] = bytes(rng.randrange(256) for _ in range(min(k, n - at)))
        elif op == 2:
            del out[at:at + rng.randint(1, 256)]
        elif op == 3:
            out[at:at] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 32)))
        elif op == 4:
            del out[rng.randrange(n):]
        elif op == 5:
            word = rng.choice([0, 1, 0xFFFF, 0x7FFFFFFF, 0xFFFFFFFF, 60000, n, n * 2])
            out[at:at + 4] = word.to_bytes(4, "little")[:max(0, min(4, n - at))]
        else:
            k = rng.randint(1, 128)
            out[at:at] = out[at:at + k]
    return bytes(out)


_NUMBER = re.compile(r"(?<![\w.])-?\d+(\.\d+)?([eE][-+]?\d+)?(?![\w.])")
_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')


def mutate_text(rng: random.Random, text: str) -> bytes:
    for _ in range(rng.randint(1, 3)):
        lines = text.split("\n")
        op = rng.randrange(9)
        if op == 0 and _NUMBER.search(text):
            ms = list(_NUMBER.finditer(text))
            m = rng.choice(ms)
            text = text[:m.start()] + rng.choice(EXTREMES) + text[m.end():]
        elif op == 1 and _STRING.search(text):
            m = rng.choice(list(_STRING.finditer(text)))
            text = text[:m.start()] + rng.choice(HOSTILE) + text[m.end():]
        elif op == 2 and len(lines) > 1:
            del lines[rng.randrange(len(lines))]
            text = "\n".join(lines)
        elif op == 3:
            i = rng.randrange(len(lines))
            lines.insert(i, lines[i])
            text = "\n".join(lines)
        elif op == 4 and len(lines) > 1:
            i, j = rng.randrange(len(lines)), rng.randrange(len(lines))
            lines[i], lines[j] = lines[j], lines[i]
            text = "\n".join(lines)
        elif op == 5:
            text = text[:rng.randrange(len(text) + 1)]
        elif op == 6:
            i = rng.randrange(len(text) + 1)
            text = text[:i] + rng.choice(["[", "]", "{", "}", "=", ",", "\"", "\n", "#", "\\", "[[shots]]\n"]) + text[i:]
        elif op == 7 and _NUMBER.search(text):
            m = rng.choice(list(_NUMBER.finditer(text)))
            v = float(m.group())
            text = text[:m.start()] + repr(v * rng.choice([-1, 2, 0.5, 1e6, 1.01])) + text[m.end():]
        else:
            return mutate_bytes(rng, text.encode("utf-8"), header=len(text))
    return text.encode("utf-8")


# --------------------------------------------------------------------------- the inputs
@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> dict:
    from lut.baselines import baseline_lut
    from lut.io import write_lut
    from tests.conftest import make_sim_session
    base = tmp_path_factory.mktemp("fuzz")
    s = make_sim_session(base / "s", radii=(30,), width_px=64, exposures=(0.05, 0.25))
    bare = base / "bare"                                 # the same session without its journal
    shutil.copytree(s, bare)
    (bare / "journal.jsonl").unlink()
    write_lut(baseline_lut("cdrf", width=16, height=4, l_d_mm=8.0), base / "a" / "lut.exr")
    write_lut(baseline_lut("lambert", width=16, height=4), base / "b" / "lut.exr")
    return {"session": s, "bare": bare, "lut_a": base / "a" / "lut.exr", "lut_b": base / "b" / "lut.exr"}


def _hashes(*folders: Path) -> dict[str, str]:
    return {str(p): hashlib.sha256(p.read_bytes()).hexdigest()
            for f in folders for p in sorted(f.rglob("*")) if p.is_file()}


class _Hang(Exception):
    pass


def _alarm(signum, frame):
    raise _Hang("over 30 s")


def _run(fn, argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    signal.alarm(30)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = fn(argv)
    finally:
        signal.alarm(0)
    return rc, out.getvalue(), err.getvalue()


def _refusal_or_ok(rc: int, err: str, what: str) -> None:
    assert rc in (0, 1), f"{what}: exit {rc}\n{err}"
    if rc == 1:
        lines = [ln for ln in err.strip().splitlines() if not ln.startswith(("  hint: ", "warning: "))]
        assert len(lines) == 1, f"{what}: not one line\n{err}"


def _legit_session(folder: Path, what: str) -> None:
    """A session that passed calibrate's checks: every recorded shot is as the journal recorded it,
    with the plan's exposure, and no file is named twice."""
    from acquire.journal import file_sha256, read_journal
    from acquire.session import read_session
    s = read_session(folder)
    j = read_journal(folder)
    paths = [s.shot_path(shot) for shot in s.shots]
    assert len(set(paths)) == len(paths), what
    for shot, p in zip(s.shots, paths):
        rec = j.record(shot.file)
        if rec is None:
            continue
        assert rec.get("bytes") in (None, p.stat().st_size), what
        assert rec.get("sha256") in (None, file_sha256(p)), what
        if rec.get("exposure_s") and shot.exposure_s:
            assert abs(math.log2(shot.exposure_s / rec["exposure_s"])) < 1e-6, what


def test_fuzz(inputs, tmp_path):
    from app.acquire_cli import main as acquire_main
    from app.calibrate_cli import main as calibrate_main
    from app.lut_cli import main as lut_main
    from lut.io import read_lut

    rng = random.Random(SEED)
    s, bare = inputs["session"], inputs["bare"]
    lut_a, lut_b = inputs["lut_a"], inputs["lut_b"]
    values_a = read_lut(lut_a).values
    old_handler = signal.signal(signal.SIGALRM, _alarm)
    stats = {"cases": 0, "refused": 0}
    try:
        targets = [("session.toml", s / "session.toml"), ("journal.jsonl", s / "journal.jsonl"),
                   ("lut.json", lut_a.with_suffix(".json"))]
        dngs = sorted((s / "raw").glob("*.dng")) + sorted((bare / "raw").glob("*.dng"))
        plan = [(k, p) for k, p in targets for _ in range(COUNTS[k])]
        plan += [("dng", dngs[i % len(dngs)]) for i in range(COUNTS["dng"])]
        for case, (kind, path) in enumerate(plan):
            original = path.read_bytes()
            mutated = original
            while mutated == original:
                mutated = (mutate_bytes(rng, original) if kind == "dng"
                           else mutate_text(rng, original.decode("utf-8")))
            what = f"case {case} ({kind}, seed {SEED}): {path.name} mutated"
            path.write_bytes(mutated)
            try:
                folders = (lut_a.parent, lut_b.parent) if kind == "lut.json" else (path.parents[1 if kind == "dng" else 0],)
                before = _hashes(*folders)
                if kind == "lut.json":
                    rc, out, err = _run(lut_main, ["compare", str(lut_a), str(lut_b)])
                    _refusal_or_ok(rc, err, what)
                    if rc == 0:          # whatever lut.json says, the numbers read are the EXR's
                        assert np.array_equal(read_lut(lut_a).values, values_a), what
                else:
                    folder = bare if bare in path.parents else s
                    runs = [(calibrate_main, [str(folder), "--check-only", "-q"])]
                    if kind != "dng":
                        runs.append((acquire_main, ["status", str(folder)]))
                    for fn, argv in runs:
                        rc, out, err = _run(fn, argv)
                        _refusal_or_ok(rc, err, f"{what}; {argv[0] if fn is acquire_main else 'calibrate'}")
                        if fn is calibrate_main:
                            if kind == "dng" and folder == s:
                                assert rc == 1, f"{what}: a changed RAW accepted with its sha256 in the journal"
                            if rc == 0:
                                _legit_session(folder, what)
                            stats["refused"] += rc
                assert _hashes(*folders) == before, f"{what}: an input changed"
            except _Hang:
                pytest.fail(f"{what}: over 30 s")
            finally:
                path.write_bytes(original)
            stats["cases"] += 1
    finally:
        signal.signal(signal.SIGALRM, old_handler)
    assert stats["cases"] >= 2000
    # the fuzz reaches both outcomes: neither everything refused nor everything accepted
    assert 0.2 * stats["cases"] < stats["refused"] < 0.95 * stats["cases"], stats


def test_fuzz_through_the_real_interpreter(inputs, tmp_path):
    """A few mutations through ``python -m``: stderr, as a person sees it, holds no traceback."""
    rng = random.Random(SEED + 1)
    s = tmp_path / "s"
    shutil.copytree(inputs["session"], s)
    text = (s / "session.toml").read_text()
    raw = s / "raw" / "r30_cross_250ms.dng"
    data = raw.read_bytes()
    for i in range(2):
        (s / "session.toml").write_bytes(mutate_text(rng, text))
        if i % 2:
            raw.write_bytes(mutate_bytes(rng, data))
        for argv in (["app.calibrate_cli", str(s), "-q", "--check-only"], ["app.acquire_cli", "status", str(s)]):
            res = subprocess.run([sys.executable, "-m", *argv], cwd=ROOT, capture_output=True, text=True, timeout=60)
            assert res.returncode in (0, 1) and "Traceback" not in res.stderr, res.stderr
