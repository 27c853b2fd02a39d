"""Messages that name what the user can act on (issue 13, item 10): a full disk names the
output file, not the hidden temporary folder it was written in; a video whose metadata
rotates a sideways pan into an up-down one says so and how to undo it."""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from cli_helpers import other_lines
from dmpano.bundle import BundleWriter
from dmpano.errors import OutputError
from dmpano.io import open_frames
from dmpano.synth import SweepConfig, bundled_panorama, write_sweep

SRC = Path(__file__).resolve().parents[1] / "src"
SWEEP = SweepConfig(
    width=192, height=144, focal_px=192.0, seed=1, pan_deg=150.0, overlap_deg=0.0,
    pan_speed_deg=2.5,
)  # fmt: skip
NO_SPACE = os.strerror(errno.ENOSPC)
#: ffmpeg quiet, overwriting, reading the file that follows
FFMPEG = ["ffmpeg", "-v", "error", "-y", "-i"]


class _FullDisk:
    """An encoded image whose write fails as on a full disk."""

    def tofile(self, path) -> None:
        raise OSError(errno.ENOSPC, NO_SPACE, str(path))


def test_a_full_disk_names_the_output_file(tmp_path, monkeypatch):
    out = tmp_path / "new" / "b"
    monkeypatch.setattr(cv2, "imencode", lambda *args, **kwargs: (True, _FullDisk()))
    with pytest.raises(OutputError) as info, BundleWriter(out) as w:
        w.write_image("panorama.jpg", np.zeros((8, 8, 3), np.uint8))
    message = str(info.value)
    assert message.startswith(f"cannot write {out / 'panorama.jpg'}: {NO_SPACE}; "), message
    assert ".tmp-" not in message and "free some space" in message
    assert list(tmp_path.iterdir()) == []  # no temporary folder, no parent folder made


def test_an_os_error_in_the_bundle_names_the_output_file(tmp_path):
    out = tmp_path / "b"
    with pytest.raises(OutputError) as info, BundleWriter(out) as w:
        raise OSError(errno.ENOSPC, NO_SPACE, str(w.path / "tiles" / "0" / "1_2.jpg"))
    message = str(info.value)
    assert message.startswith(f"cannot write {out / 'tiles' / '0' / '1_2.jpg'}: "), message
    assert ".tmp-" not in message
    assert list(tmp_path.iterdir()) == []


def test_an_error_naming_no_file_of_the_bundle_is_left_alone(tmp_path):
    with pytest.raises(ValueError, match=r"^unrelated$"), BundleWriter(tmp_path / "b"):
        raise ValueError("unrelated")


@pytest.fixture(scope="module")
def rotated(tmp_path_factory) -> tuple[Path, Path]:
    """(the sweep's video, the same stream marked rotated by 90° for display)."""
    if shutil.which("ffmpeg") is None:
        pytest.skip("ffmpeg is needed to mark a video as rotated")
    root = tmp_path_factory.mktemp("rotated") / "sweep"
    write_sweep(bundled_panorama(), root, SWEEP, video="mp4v", verify_video=False)
    marked = root.parent / "marked.mp4"
    subprocess.run(
        [*FFMPEG, str(root / "sweep.mp4"), "-c", "copy", "-metadata:s:v:0", "rotate=90", marked],
        check=True,
        timeout=120,
    )
    return root / "sweep.mp4", marked


def test_a_rotated_video_says_its_frames_are_rotated(tmp_path, rotated):
    plain, marked = rotated
    with open_frames(plain) as source:
        assert source.orientation_deg == 0 and "orientation_deg" not in source.info()
    with open_frames(marked) as source:
        # OpenCV applies the rotation: the landscape sweep comes out upright
        assert source.orientation_deg in (90, 270)
        assert (source.width, source.height) == (SWEEP.height, SWEEP.width)
        assert source.info()["orientation_deg"] == source.orientation_deg
    out = tmp_path / "b"
    proc = subprocess.run(
        [sys.executable, "-m", "dmpano", "build", str(marked), "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
        env={**os.environ, "PYTHONPATH": str(SRC)},
    )
    assert proc.returncode == 2, proc.stderr
    lines = other_lines(proc.stderr)
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "the video's metadata rotates them by" in lines[0], lines[0]
    assert "rotate=0" in lines[0] and "hardly moves" not in lines[0]
    assert not out.exists()
    # the fix the message gives: the same frames, not rotated
    fixed = tmp_path / "fixed.mp4"
    subprocess.run(
        [*FFMPEG, str(marked), "-c", "copy", "-metadata:s:v:0", "rotate=0", str(fixed)],
        check=True,
        timeout=120,
    )
    with open_frames(fixed) as source:
        assert source.orientation_deg == 0
        assert (source.width, source.height) == (SWEEP.width, SWEEP.height)
