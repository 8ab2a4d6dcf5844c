"""HotFolderCamera with a real camera DNG (read from the shared folder, copied into tmp_path only)."""
from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest

from core.errors import UserError
from acquire.hotfolder import HotFolderCamera
from acquire.rig import Camera

REAL_DNG = Path(__file__).resolve().parents[3] / "shared" / "realdata" / "canon_eos60d_mlvapp_img.dng"


@pytest.fixture(scope="module")
def dng_bytes() -> bytes:
    if not REAL_DNG.exists():
        pytest.skip(f"{REAL_DNG} not found")
    return REAL_DNG.read_bytes()


@pytest.fixture
def hot(tmp_path) -> Path:
    folder = tmp_path / "hot"
    folder.mkdir()
    return folder


@pytest.fixture
def dest(tmp_path) -> Path:
    return tmp_path / "session" / "raw" / "r50_cross_ev0.dng"


def camera(folder: Path, **options) -> HotFolderCamera:
    return HotFolderCamera(folder, **{"timeout_s": 5.0, "settle_s": 0.15, **options})


class SlowWriter(threading.Thread):
    """Writes ``data`` to ``path`` in small chunks with pauses, as tethering software over USB does."""

    def __init__(self, path: Path, data: bytes, *, chunks: int = 30, pause_s: float = 0.005):
        super().__init__()
        self.path, self.data, self.chunks, self.pause_s = path, data, chunks, pause_s
        self.finished_at: float | None = None

    def run(self) -> None:
        step = -(-len(self.data) // self.chunks)
        with open(self.path, "wb") as fh:
            for i in range(0, len(self.data), step):
                fh.write(self.data[i:i + step])
                fh.flush()
                time.sleep(self.pause_s)
        self.finished_at = time.monotonic()


def test_is_a_camera(hot):
    cam = camera(hot)
    assert isinstance(cam, Camera)
    assert str(hot) in cam.name


def test_takes_a_slowly_written_raw_only_when_complete(hot, dest, dng_bytes):
    writer = SlowWriter(hot / "IMG_0001.DNG", dng_bytes)
    asked = []
    cam = camera(hot, on_waiting=lambda exposure_s: (asked.append(exposure_s), writer.start()))
    try:
        assert cam.capture(dest, exposure_s=0.25) == dest
        returned_at = time.monotonic()
    finally:
        writer.join()
    assert asked == [0.25]
    assert writer.finished_at is not None and returned_at > writer.finished_at
    assert dest.read_bytes() == dng_bytes
    assert list(hot.iterdir()) == []  # moved, not copied
    assert [p.name for p in dest.parent.iterdir()] == [dest.name]  # no temporary left beside it


def test_a_truncated_raw_is_not_taken_and_is_left_in_place(hot, dest, dng_bytes):
    half = hot / "IMG_0002.DNG"
    head = dng_bytes[: len(dng_bytes) // 2]
    cam = camera(hot, timeout_s=0.6, settle_s=0.1, on_waiting=lambda _e: half.write_bytes(head))
    with pytest.raises(UserError) as info:
        cam.capture(dest, exposure_s=0.25)
    assert info.value.where == str(half)
    assert info.value.what.startswith("RAW still incomplete or damaged after 0.6 s (LibRaw:")
    assert half.read_bytes() == head
    assert not dest.exists()

    # the rest arrives during the next capture: now it is new and complete, and taken
    def finish(_exposure_s: float) -> None:
        with open(half, "ab") as fh:
            fh.write(dng_bytes[len(dng_bytes) // 2:])

    cam.on_waiting = finish
    cam.timeout_s = 5.0
    assert cam.capture(dest, exposure_s=0.25) == dest
    assert dest.read_bytes() == dng_bytes
    assert not half.exists()


def test_a_non_raw_file_is_refused_and_left_in_place(hot, dest):
    jpeg = hot / "IMG_0003.JPG"
    content = b"\xff\xd8\xff\xe0" + b"\x00JFIF" + bytes(2000)
    cam = camera(hot, on_waiting=lambda _e: jpeg.write_bytes(content))
    with pytest.raises(UserError) as info:
        cam.capture(dest, exposure_s=0.25)
    assert info.value.where == str(jpeg)
    assert info.value.what == ("not a RAW file that LibRaw can read (LibRaw: Unsupported file format or not RAW "
                               "file); left it in place")
    assert info.value.hint == "set the camera to save RAW (or RAW+JPEG) and capture again"
    assert jpeg.read_bytes() == content
    assert not dest.exists()


def test_raw_plus_jpeg_takes_the_raw_and_leaves_the_jpeg(hot, dest, dng_bytes):
    def shoot(_e: float) -> None:
        (hot / "IMG_0004.JPG").write_bytes(b"\xff\xd8\xff\xe0" + bytes(500))
        (hot / "IMG_0004.DNG").write_bytes(dng_bytes)

    assert camera(hot, on_waiting=shoot).capture(dest, exposure_s=0.25) == dest
    assert dest.read_bytes() == dng_bytes
    assert [p.name for p in hot.iterdir()] == ["IMG_0004.JPG"]


def test_files_already_there_are_not_taken(hot, dest, dng_bytes):
    old = hot / "IMG_0000.DNG"
    old.write_bytes(dng_bytes)
    with pytest.raises(UserError) as info:
        camera(hot, timeout_s=0.3).capture(dest, exposure_s=0.25)
    assert info.value.message().splitlines()[0] == f"hot folder {hot}: no new file within 0.3 s"
    assert old.exists() and not dest.exists()


def test_temporary_names_are_ignored_until_renamed(hot, dest, dng_bytes):
    def shoot(_e: float) -> None:
        part = hot / "IMG_0005.DNG.part"
        part.write_bytes(dng_bytes[:1000])
        (hot / ".IMG_0005.DNG.swp").write_bytes(b"x")
        with open(part, "ab") as fh:
            fh.write(dng_bytes[1000:])
        os.replace(part, hot / "IMG_0005.DNG")

    assert camera(hot, on_waiting=shoot).capture(dest, exposure_s=0.25) == dest
    assert dest.read_bytes() == dng_bytes


def test_two_new_raws_are_refused(hot, dest, dng_bytes):
    def burst(_e: float) -> None:
        (hot / "A.DNG").write_bytes(dng_bytes)
        (hot / "B.DNG").write_bytes(dng_bytes)

    with pytest.raises(UserError, match="2 new RAW files appeared for one shot: A.DNG, B.DNG; left them in place"):
        camera(hot, on_waiting=burst).capture(dest, exposure_s=0.25)
    assert sorted(p.name for p in hot.iterdir()) == ["A.DNG", "B.DNG"]


def test_a_file_still_growing_at_the_timeout_is_named(hot, dest, dng_bytes):
    stop = threading.Event()
    path = hot / "IMG_0006.DNG"

    def trickle() -> None:
        with open(path, "wb") as fh:
            while not stop.is_set():
                fh.write(b"\x00" * 64)
                fh.flush()
                stop.wait(0.01)

    thread = threading.Thread(target=trickle)
    cam = camera(hot, timeout_s=0.4, settle_s=0.2, on_waiting=lambda _e: thread.start())
    try:
        with pytest.raises(UserError, match=r"IMG_0006.DNG still being written after 0.4 s"):
            cam.capture(dest, exposure_s=0.25)
    finally:
        stop.set()
        thread.join()


def test_missing_folder_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match=r"hot folder .*nowhere: not an existing folder"):
        HotFolderCamera(tmp_path / "nowhere")
