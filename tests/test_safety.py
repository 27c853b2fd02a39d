"""Data safety (issue 13): ``--force`` never deletes the input, damaged videos are read past
their damage and say so, and file names that are not UTF-8 work end to end."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest

from cli_helpers import assert_one_error_line
from dmpano.bundle import Bundle, BundleWriter
from dmpano.errors import OutputError
from dmpano.io import open_frames
from dmpano.io.frames import MAX_UNDECODABLE_RUN, VideoSource, warn_shortfall
from dmpano.io.names import display_path, utf8_alias
from dmpano.synth import SweepConfig, bundled_panorama, write_sweep
from dmpano.view.export import export_site
from dmpano.view.site import assemble

W, H = 192, 144
SMALL = dict(width=W, height=H, focal_px=192.0, seed=1)
#: a full turn plus overlap, 2.5° a frame (as in test_build_cli)
CLOSING = SweepConfig(**SMALL, pan_speed_deg=2.5, max_pan_deg_per_frame=3.0)
#: 150°, the circle never closes: a short build
PARTIAL = SweepConfig(**SMALL, pan_deg=150.0, overlap_deg=0.0, pan_speed_deg=2.5)
SRC = Path(__file__).resolve().parents[1] / "src"
#: a byte that makes a file name not UTF-8
BAD = b"\xff"


def dmpano(*args, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    """Run ``python -m dmpano`` on this checkout's sources; bytes arguments are file names
    (not UTF-8, perhaps)."""
    argv = [os.fsdecode(a) if isinstance(a, bytes) else str(a) for a in args]
    return subprocess.run(
        [sys.executable, "-m", "dmpano", *argv],
        cwd=cwd,
        capture_output=True,
        text=True,
        errors="backslashreplace",
        timeout=300,
        check=False,
        env={**os.environ, "PYTHONPATH": str(SRC), **(env or {})},
    )


def tree_digest(root: Path) -> dict[str, str]:
    """Every file under ``root`` (links followed) -> sha256 of its bytes."""
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_file():
            out[p.relative_to(root).as_posix()] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("safety_sweeps")
    out = {}
    for name, cfg in (("closing", CLOSING), ("partial", PARTIAL)):
        write_sweep(
            bundled_panorama(), root / name, cfg, video="mp4v", verify_video=False, cylinder=False
        )
        out[name] = root / name
    return out


@pytest.fixture(scope="module")
def old_bundle(tmp_path_factory, sweeps) -> Path:
    """A bundle built from the partial sweep's first frames (to be replaced with --force)."""
    from dmpano.pipeline import build

    out = tmp_path_factory.mktemp("safety_bundle") / "b"
    build(sweeps["partial"] / "frames", out)
    return out


# --- 1. --force never deletes the input ----------------------------------------------------


@pytest.fixture
def work(tmp_path, sweeps) -> Path:
    """A folder with the user's files: ``frames/`` (PNGs), ``dir/clip.mp4``, ``user/``
    (a folder of the user's own files) and ``link`` -> ``frames``."""
    shutil.copytree(sweeps["partial"] / "frames", tmp_path / "frames")
    (tmp_path / "dir").mkdir()
    shutil.copyfile(sweeps["partial"] / "sweep.mp4", tmp_path / "dir" / "clip.mp4")
    (tmp_path / "user").mkdir()
    (tmp_path / "user" / "notes.txt").write_text("the user's own notes\n")
    (tmp_path / "link").symlink_to("frames", target_is_directory=True)
    return tmp_path


REFUSED = [
    (("build", "frames/", "-o", "frames/", "--force"), "it is the input frames"),
    (("build", "frames", "-o", "frames/.", "--force"), "it is the input frames"),
    (("build", "dir/clip.mp4", "-o", "dir", "--force"), "it contains the input dir/clip.mp4"),
    (("build", "frames", "-o", "frames/bundle"), "it lies inside the input frames"),
    (("build", "link", "-o", "frames", "--force"), "it is the input link"),
    (("build", "frames", "-o", "link", "--force"), "it is the input frames"),
    (("build", "frames/*.png", "-o", "frames", "--force"), "it contains the input frames/"),
    (("build", "dir/clip.mp4", "-o", ".", "--force"), "it contains the input dir/clip.mp4"),
    (("build", "dir/clip.mp4", "-o", "user", "--force"), "neither empty nor a dmpano bundle"),
    (("build", "dir/clip.mp4", "-o", "user"), "user exists; pass --force"),
    (("motion", "dir/clip.mp4", "-o", "dir/clip.mp4"), "it is the input dir/clip.mp4"),
    (("synth", "frames/00000.png", "-o", "frames", "--force"), "it contains the input"),
    (("synth", "frames/00000.png", "-o", "user", "--force"), "neither empty nor a sweep folder"),
]


@pytest.mark.parametrize(("argv", "fragment"), REFUSED, ids=[" ".join(a) for a, _ in REFUSED])
def test_an_output_that_would_touch_the_input_is_refused(work, argv, fragment):
    before = tree_digest(work)
    names = sorted(p.name for p in work.iterdir())
    proc = dmpano(*argv, cwd=work)
    assert_one_error_line(proc, fragment)
    assert tree_digest(work) == before  # every input byte for byte, nothing written
    assert sorted(p.name for p in work.iterdir()) == names  # no temporary folder either


def test_export_refuses_its_own_bundle(tmp_path, old_bundle):
    bundle = tmp_path / "B"
    shutil.copytree(old_bundle, bundle)
    dist = tmp_path / "dist"
    dist.mkdir()
    (dist / "index.html").write_text("<!doctype html><title>t</title>")
    env = {"DMPANO_VIEWER_DIST": str(dist)}
    before = tree_digest(tmp_path)
    for out, fragment in (
        ("B", "it is the input B"),
        ("B/site", "it lies inside the input B"),
        (".", "it contains the input"),
        ("dist", "it is the input"),
    ):
        proc = dmpano("export", "B", "-o", out, "--force", cwd=tmp_path, env=env)
        assert_one_error_line(proc, fragment)
        assert tree_digest(tmp_path) == before
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "a.txt").write_text("mine")
    proc = dmpano("export", "B", "-o", "mine", "--force", cwd=tmp_path, env=env)
    assert_one_error_line(proc, "neither empty nor an exported site")
    assert (tmp_path / "mine" / "a.txt").read_text() == "mine"
    # an exported site, and an empty folder, are replaced
    (tmp_path / "empty").mkdir()
    for out in ("site", "site", "empty"):
        proc = dmpano("export", "B", "-o", out, "--force", cwd=tmp_path, env=env)
        assert proc.returncode == 0, proc.stderr
        assert (tmp_path / out / "site.json").is_file()
    assert Bundle.open(bundle).manifest == Bundle.open(old_bundle).manifest


def test_force_replaces_a_bundle_or_an_empty_folder(tmp_path, old_bundle, sweeps):
    # a recursive glob that also matches the old bundle's images reads only the frames
    frames = tmp_path / "shots"
    shutil.copytree(sweeps["partial"] / "frames", frames)
    out = frames / "bundle"
    shutil.copytree(old_bundle, out)
    (out / "stale.txt").write_text("from the old build")
    argv = ("build", "shots/**/*.png", "-o", "shots/bundle", "--no-objects")
    proc = dmpano(*argv, "--force", "-q", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert not (out / "stale.txt").exists()
    n_frames = len(list(frames.glob("*.png")))
    assert Bundle.open(out).manifest["source"]["frames_read"] == n_frames == Bundle.open(out).frames
    assert sorted(p.name for p in tmp_path.iterdir()) == ["shots"]
    # an empty folder is replaced too
    (tmp_path / "empty").mkdir()
    with BundleWriter(tmp_path / "empty", force=True) as w:
        shutil.copytree(old_bundle, w.path, dirs_exist_ok=True)
    assert Bundle.open(tmp_path / "empty").manifest == Bundle.open(old_bundle).manifest


def test_bundle_writer_refuses_a_user_folder_and_cleans_its_parents(tmp_path):
    user = tmp_path / "user"
    user.mkdir()
    (user / "a.txt").write_text("x")
    with pytest.raises(OutputError, match="neither empty nor a dmpano bundle"):
        BundleWriter(user, force=True)
    with pytest.raises(OutputError, match="it contains the input"):
        BundleWriter(tmp_path, force=True, protect=[user / "a.txt"])
    # a failed write leaves no parent folder it created
    with pytest.raises(RuntimeError), BundleWriter(tmp_path / "new" / "deeper" / "b"):
        raise RuntimeError
    assert sorted(p.name for p in tmp_path.iterdir()) == ["user"]


def test_export_wraps_write_errors(tmp_path, old_bundle, monkeypatch):
    dist = tmp_path / "dist"
    dist.mkdir()
    (dist / "index.html").write_text("<!doctype html>")
    site = assemble(old_bundle, dist)
    try:

        def full(*_args, **_kwargs):
            raise OSError(28, "No space left on device")

        monkeypatch.setattr(shutil, "copyfile", full)
        with pytest.raises(OutputError, match="No space left on device; check the free space"):
            export_site(site, tmp_path / "site")
    finally:
        site.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dist"]


# --- 2. damaged videos ----------------------------------------------------------------------


def reference_read(path: Path) -> tuple[int, int]:
    """(frames OpenCV decodes, failed reads before the last decoded frame), reading on past
    failures with OpenCV alone: the oracle for dmpano's reader."""
    with utf8_alias(path) as name:  # cv2 crashes on a file name that is not UTF-8
        cap = cv2.VideoCapture(str(name), cv2.CAP_FFMPEG)
    ok_count, fails, run = 0, 0, 0
    try:
        while run < MAX_UNDECODABLE_RUN:
            ok, img = cap.read()
            if ok and img is not None:
                ok_count, fails, run = ok_count + 1, fails + run, 0
            else:
                run += 1
    finally:
        cap.release()
    return ok_count, fails


def damaged_copy(video: Path, out: Path) -> tuple[int, int]:
    """Copy ``video`` to ``out`` with random bytes over a stretch in the middle, chosen so
    that OpenCV fails to decode at least one frame there (and decodes frames after it)."""
    data = video.read_bytes()
    rng = np.random.default_rng(0)
    for offset in np.linspace(0.4, 0.7, 7):
        at = int(len(data) * offset)
        noise = rng.integers(0, 256, 2000, dtype=np.uint8).tobytes()
        out.write_bytes(data[:at] + noise + data[at + len(noise) :])
        read, fails = reference_read(out)
        if fails >= 1:
            return read, fails
    pytest.fail("test setup: no corruption of the video made OpenCV fail on a frame")


def announced(path: Path) -> int:
    with utf8_alias(path) as name:
        cap = cv2.VideoCapture(str(name), cv2.CAP_FFMPEG)
    try:
        return int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()


def check_reads_past_the_damage(video: Path) -> None:
    read, fails = reference_read(video)
    source = open_frames(video)
    indices = [f.index for f in source]
    info = source.info()
    assert info["frames_read"] == len(indices) == read
    assert info["frames_undecodable"] == fails >= 1
    assert info["frames_announced"] == announced(video)
    assert indices == sorted(set(indices)) and indices[-1] == info["frames_announced"] - 1
    line = source.shortfall()
    assert line == (
        f"video {video}: read {read} of the {announced(video)} frames it announces ({fails} "
        f"could not be decoded and {'was' if fails == 1 else 'were'} skipped); the panorama is "
        "built from the frames read"
    )


def test_a_damaged_mp4v_video_is_read_past_the_damage(tmp_path, sweeps):
    damaged_copy(sweeps["closing"] / "sweep.mp4", tmp_path / "damaged.mp4")
    check_reads_past_the_damage(tmp_path / "damaged.mp4")


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="needs the ffmpeg program (libx264)")
def test_a_damaged_h264_video_is_read_past_the_damage(tmp_path, sweeps):
    h264 = tmp_path / "h264.mp4"
    subprocess.run(
        [
            *("ffmpeg", "-v", "error", "-i", str(sweeps["closing"] / "sweep.mp4")),
            *("-c:v", "libx264", "-g", "30", "-pix_fmt", "yuv420p", "-y", str(h264)),
        ],
        check=True,
        timeout=120,
    )
    damaged_copy(h264, tmp_path / "damaged.mp4")
    check_reads_past_the_damage(tmp_path / "damaged.mp4")


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="needs the ffmpeg program (libx264)")
def test_a_damaged_h264_video_read_shrunk_by_pyav_skips_the_same_frames(
    tmp_path, sweeps, monkeypatch
):
    """Frames delivered smaller than decoded go through PyAV (VideoSource._iter_pyav): the
    damaged stretch costs the same frames as OpenCV's reader, and the rest keep their
    input indices."""
    h264 = tmp_path / "h264.mp4"
    subprocess.run(
        [
            *("ffmpeg", "-v", "error", "-i", str(sweeps["closing"] / "sweep.mp4")),
            *("-c:v", "libx264", "-g", "30", "-pix_fmt", "yuv420p", "-y", str(h264)),
        ],
        check=True,
        timeout=120,
    )
    read, fails = damaged_copy(h264, tmp_path / "damaged.mp4")
    full = open_frames(tmp_path / "damaged.mp4")
    expected = [f.index for f in full]

    def not_opencv(self):
        raise AssertionError("a shrunk read from frame 0 must go through PyAV")

    monkeypatch.setattr(VideoSource, "_iter_opencv", not_opencv)
    shrunk = open_frames(tmp_path / "damaged.mp4")
    shrunk.read_at((W // 2, H // 2))
    frames = list(shrunk)
    assert [f.index for f in frames] == expected and len(expected) == read
    assert (shrunk.frames_read, shrunk.frames_undecodable) == (read, fails)
    assert {f.image.shape for f in frames} == {(H // 2, W // 2, 3)}


def test_a_truncated_video_says_how_many_frames_are_missing(tmp_path, sweeps, caplog):
    # AVI announces its frame count in the header, so a cut-off file still claims it
    avi = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(avi), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (W, H))
    assert writer.isOpened(), "test setup: VideoWriter could not open"
    pngs = sorted((sweeps["closing"] / "frames").glob("*.png"))
    for png in pngs:
        writer.write(cv2.imread(str(png)))
    writer.release()
    data = avi.read_bytes()
    avi.write_bytes(data[: len(data) // 2])
    read, fails = reference_read(avi)
    source = open_frames(avi)
    assert sum(1 for _ in source) == read == source.frames_read
    assert 0 < read < len(pngs) == source.frame_count == announced(avi)
    assert source.frames_undecodable == fails
    missing = len(pngs) - read - fails
    with caplog.at_level(logging.WARNING, logger="dmpano.io.frames"):
        line = warn_shortfall(source)
    assert f"read {read} of the {len(pngs)} frames it announces" in line
    assert f"the last {missing} are missing: the file may be truncated" in line
    assert [r.getMessage() for r in caplog.records] == [line]


def test_a_clean_video_has_no_shortfall(sweeps):
    source = open_frames(sweeps["partial"] / "sweep.mp4")
    n = sum(1 for _ in source)
    assert source.info()["frames_read"] == n == source.frame_count
    assert source.frames_undecodable == 0 and source.shortfall() is None


# --- 2 + 3 end to end: a damaged video under a name that is not UTF-8 ------------------------


def bad_name(folder: Path, stem: bytes, suffix: bytes = b"") -> Path:
    """``folder / (stem + b"\\xff" + suffix)``, or skip where the file system refuses it."""
    path = Path(os.fsdecode(os.fsencode(folder) + b"/" + stem + BAD + suffix))
    try:
        path.touch()
        path.unlink()
    except (OSError, UnicodeError):
        pytest.skip("the file system refuses file names that are not UTF-8")
    return path


def test_a_damaged_video_with_a_non_utf8_name_builds_a_full_turn(tmp_path, sweeps):
    video = bad_name(tmp_path, b"bad", b"name.mp4")
    read, fails = damaged_copy(sweeps["closing"] / "sweep.mp4", video)
    before = set(Path(tempfile.gettempdir()).glob("dmpano-name-*"))
    proc = dmpano("build", os.fsencode(video.name), "-o", "out", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    warnings = [ln for ln in proc.stderr.splitlines() if ln.startswith("dmpano: warning:")]
    assert len(warnings) == 1 and f"video bad\\xffname.mp4: read {read} of the " in warnings[0]
    assert "partial panorama" not in proc.stderr  # the damage no longer ends the pan early
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_bytes())
    src = manifest["source"]
    assert src["path"] == "bad\\xffname.mp4" == display_path(video.name)
    assert src["frames_read"] == read == len(manifest["frames"])
    assert src["frames_undecodable"] == fails
    assert src["frames_announced"] == src["frame_count"] == read + fails
    assert manifest["panorama"]["wraps"] is True
    assert set(Path(tempfile.gettempdir()).glob("dmpano-name-*")) <= before  # link removed


def test_a_non_utf8_folder_builds_into_a_non_utf8_output(tmp_path, sweeps):
    folder = bad_name(tmp_path, b"shots")
    shutil.copytree(sweeps["partial"] / "frames", folder)
    out = bad_name(tmp_path, b"out")
    proc = dmpano("build", os.fsencode(folder), "-o", os.fsencode(out), "-q", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    bundle = Bundle.open(out)
    assert bundle.manifest["source"]["path"] == display_path(folder)
    assert display_path(folder).endswith("shots\\xff")
    assert bundle.frames == len(list(folder.iterdir())) == bundle.manifest["source"]["frames_read"]
    assert (out / "report.html").is_file()


# --- 5. no pair registers: the message says so ---------------------------------------------


def test_no_registered_pair_is_not_blamed_on_a_still_camera():
    from types import SimpleNamespace

    from dmpano.errors import InputError
    from dmpano.motion.result import PairStatus
    from dmpano.pipeline import _check_input

    def motion(index: int, status: PairStatus) -> SimpleNamespace:
        result = SimpleNamespace(status=status, ok=status is PairStatus.OK, reason="")
        return SimpleNamespace(index=index, result=result)

    statuses = [PairStatus.FIRST] + [PairStatus.NO_OVERLAP] * 3 + [PairStatus.LOW_TEXTURE]
    motions = [motion(i, s) for i, s in enumerate(statuses)]
    with pytest.raises(InputError) as err:
        _check_input(motions, W)
    message = str(err.value)
    assert message.startswith(
        "4 of 4 pairs could not be registered, so the camera's motion is unknown "
        "(3 too little overlap, 1 too little texture; frame 1: no_overlap)"
    )
    assert "hardly moves" not in message


# --- 8. numbers that are not finite are refused by name, before any frame is read ----------

NOT_FINITE = [
    (("--frame-cache-mb", "inf"), "argument --frame-cache-mb: expected a finite number, got 'inf'"),
    (("--kappa", "inf"), "argument --kappa: expected a finite number, got 'inf'"),
    (("--link-fracs", "nan", "0.5"), "argument --link-fracs: expected a finite number, got 'nan'"),
]


@pytest.mark.parametrize(("extra", "message"), NOT_FINITE, ids=[e[0] for e, _ in NOT_FINITE])
def test_numbers_that_are_not_finite_are_refused_by_option(work, extra, message):
    before = tree_digest(work)
    proc = dmpano("build", "frames", "-o", "out", *extra, cwd=work)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    # one line: the problem and where the options are, not argparse's 60-line usage
    assert proc.stderr.splitlines() == [f"dmpano build: error: {message} (see dmpano build --help)"]
    assert tree_digest(work) == before and not (work / "out").exists()
