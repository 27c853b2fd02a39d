"""``dmpano build`` end to end, as a subprocess, on small synthetic sweeps (192x144)."""

from __future__ import annotations

import argparse
import os
import re
import select
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field, fields
from pathlib import Path

import cv2
import numpy as np
import pytest

from cli_helpers import assert_one_error_line, other_lines
from dmpano.build_cli import mosaic_option_names, partial_line
from dmpano.bundle import Bundle
from dmpano.cli import EXIT_INTERRUPTED, add_config_options, build_parser, config_from_args
from dmpano.errors import ParameterError, check_param
from dmpano.mosaic.config import MosaicConfig
from dmpano.motion import MotionConfig
from dmpano.synth import SweepConfig, bundled_panorama, write_sweep

W, H = 192, 144
SMALL = dict(width=W, height=H, focal_px=192.0, seed=1)
#: a full turn plus the default 30° of overlap, 2.5° a frame: about 160 frames
CLOSING = SweepConfig(**SMALL, pan_speed_deg=2.5, max_pan_deg_per_frame=3.0)
#: 150° and no overlap: the circle never closes
PARTIAL = SweepConfig(**SMALL, pan_deg=150.0, overlap_deg=0.0, pan_speed_deg=2.5)
HFOV_DEG = 2 * np.degrees(np.arctan(W / (2 * 192.0)))  # 53.1°
#: slow motion settings (the paper's baseline), to make an interruption land midway
SLOW = ["--refine-cycles", "2", "--match-finest-level", "0", "--no-direct-refine"]


def dmpano(*args: str | Path, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "dmpano", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def _render(root: Path, name: str, config: SweepConfig) -> Path:
    out = root / name
    write_sweep(bundled_panorama(), out, config, video="mp4v", verify_video=False, cylinder=False)
    return out


@pytest.fixture(scope="session")
def sweeps(tmp_path_factory) -> dict[str, Path]:
    """``closing``: the closing sweep's mp4; ``partial``: the partial sweep's frame folder."""
    root = tmp_path_factory.mktemp("build_sweeps")
    return {
        "closing": _render(root, "closing", CLOSING) / "sweep.mp4",
        "partial": _render(root, "partial", PARTIAL) / "frames",
    }


def leftovers(folder: Path, name: str) -> list[str]:
    """Whatever of the bundle ``name`` (or its temporary folders) is in ``folder``."""
    return sorted(p.name for p in folder.iterdir() if p.name == name or f".{name}." in p.name)


def write_video(path: Path, frame: np.ndarray, n: int = 20) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, (W, H))
    assert writer.isOpened(), "test setup: VideoWriter could not open"
    for _ in range(n):
        writer.write(frame)
    writer.release()
    return path


# --- results ------------------------------------------------------------------------------


def test_closing_sweep_builds_a_360_bundle(tmp_path, sweeps):
    proc = dmpano("build", sweeps["closing"], "-o", "out", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == ""
    bundle = Bundle.open(tmp_path / "out")
    pano = bundle.manifest["panorama"]
    assert pano["wraps"] is True
    assert pano["span_deg"] == pytest.approx(360.0)
    assert pano["closure"]["frame"] is not None
    assert (tmp_path / "out" / "panorama_equirect.jpg").is_file()
    # the closing frame comes back to frame 0's view: about 360° of pan at 2.5° a frame
    assert pano["closure"]["frame"] == pytest.approx(360.0 / 2.5, abs=8)
    # a full turn's cylinder is 2 pi f wide, f the equivalent focal length
    assert pano["width"] == pytest.approx(2 * np.pi * pano["focal_px"], abs=2)
    assert pano["focal_px"] == pytest.approx(192.0, rel=0.05)
    after = pano["closure"]["residual_after_px"]
    assert after is not None and after < 1.0
    assert leftovers(tmp_path, "out") == ["out"]
    err = proc.stderr
    assert "dmpano build" in err
    for row in ("frames", "pairs OK", "span (deg)", "closing frame", "panorama size"):
        assert row in err
    assert re.search(r"wraps\s*│\s*yes", err), err
    assert str(Path("out") / "manifest.json") in err
    # stderr is a pipe, not a terminal: each stage's progress as plain lines, in order
    done = [m[1] for ln in err.splitlines() if (m := re.fullmatch(r"dmpano: ([a-z]+): done.*", ln))]
    assert done == ["motion", "objects", "closure", "mosaic", "zoom", "objects", "write", "report"]
    assert "partial panorama" not in err


def test_quiet_prints_nothing_and_the_texture_cap_shrinks_only_the_equirect(tmp_path, sweeps):
    proc = dmpano(
        "build", sweeps["closing"], "-o", "out", "--quiet", "--max-texture-px", "400", cwd=tmp_path
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "" and proc.stderr == ""
    bundle = Bundle.open(tmp_path / "out")
    pano = bundle.manifest["panorama"]
    assert pano["wraps"] is True and pano["width"] > 400
    eq = pano["equirect"]
    img = cv2.imread(str(bundle.path / eq["image"]))
    assert img.shape[1] == eq["FullPanoWidthPixels"] == 400
    assert eq["scale"] == pytest.approx(400 / pano["width"])
    # the panorama itself (what the video coding and the watch read) keeps its resolution
    assert cv2.imread(str(bundle.path / pano["image"])).shape[1] == pano["width"]


def test_partial_pan_is_a_result(tmp_path, sweeps):
    proc = dmpano("build", sweeps["partial"], "-o", "out", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    pano = Bundle.open(tmp_path / "out").manifest["panorama"]
    assert pano["wraps"] is False
    assert pano["cone"] is None and pano["equirect"] is None
    closure = pano["closure"]  # unknown figures are null in the manifest, never NaN
    assert closure["frame"] is None
    assert closure["residual_before_px"] is None and closure["residual_after_px"] is None
    assert pano["span_deg"] == pytest.approx(150.0 + HFOV_DEG, abs=25.0)
    lines = [ln for ln in proc.stderr.splitlines() if "partial panorama" in ln]
    # the span with its uncertainty, the focal length's in proportion
    sigma = pano["span_deg"] * pano["focal_sigma_px"] / pano["focal_px"]
    assert 0 < sigma < 0.1 * pano["span_deg"]
    assert lines == [partial_line(f"about {pano['span_deg']:.0f}° ± {sigma:.0f}°")]
    assert re.search(r"the pan covers about \d+° ± \d+°, it never closes", lines[0])
    assert re.search(r"wraps\s*│\s*no", proc.stderr), proc.stderr


# --- errors -------------------------------------------------------------------------------


def test_static_camera_is_an_error(tmp_path):
    rng = np.random.default_rng(0)
    tex = cv2.GaussianBlur(rng.integers(0, 256, (H, W, 3), dtype=np.uint8), (0, 0), 2)
    video = write_video(tmp_path / "static.mp4", tex)
    proc = dmpano("build", video, "-o", "out", cwd=tmp_path)
    assert_one_error_line(proc, "the camera hardly moves")
    assert leftovers(tmp_path, "out") == []


def test_pairs_that_do_not_register_are_not_a_static_camera(tmp_path):
    """Stills that share nothing (a turn too fast, or unrelated photos): the error counts
    the pairs that failed and why, and does not blame a static camera."""
    stills = tmp_path / "stills"
    stills.mkdir()
    pano = cv2.resize(
        cv2.imread(str(bundled_panorama())), (2048, 1024), interpolation=cv2.INTER_AREA
    )
    for k, x in enumerate((0, 500, 1000, 1500)):  # 320x240 views 90° apart: no overlap
        cv2.imwrite(str(stills / f"IMG_{k}.png"), pano[380:620, x : x + 320])
    proc = dmpano("build", stills, "-o", "out", cwd=tmp_path)
    assert_one_error_line(
        proc,
        "3 of 3 pairs could not be registered, so the camera's motion is unknown "
        "(3 too little overlap; frame 1: ",
    )
    assert "hardly moves" not in proc.stderr
    assert leftovers(tmp_path, "out") == []


def test_check_input_messages():
    """The message names what failed; only registered pairs with a tiny pan are a static
    camera."""
    from dmpano.errors import InputError
    from dmpano.geometry import Similarity
    from dmpano.motion.result import FrameMotion, PairResult, PairStatus
    from dmpano.pipeline import _check_input

    def fm(i, status, tu=0.0, reason=""):
        return FrameMotion(
            index=i,
            result=PairResult(Similarity(tu=tu), np.eye(3), status=status, reason=reason),
        )

    first = fm(0, PairStatus.FIRST)
    far = "the frames overlap by 3% (< 15%)"
    failed = [first, fm(1, PairStatus.NO_OVERLAP, reason=far), fm(2, PairStatus.LOW_TEXTURE)]
    failed += [fm(3, PairStatus.NO_OVERLAP, reason=far), fm(4, PairStatus.OK, tu=1.0)]
    with pytest.raises(InputError) as info:
        _check_input(failed, 100)
    msg = str(info.value)
    assert msg.startswith(
        "3 of 4 pairs could not be registered, so the camera's motion is unknown (2 too "
        f"little overlap, 1 too little texture; frame 1: {far}): consecutive frames must "
        "overlap by about half a frame or more"
    ), msg
    assert "blank sky" in msg and "hardly moves" not in msg
    static = [first] + [fm(i, PairStatus.OK, tu=1.0) for i in range(1, 5)]
    with pytest.raises(InputError, match=r"^the camera hardly moves \(it pans 4 px over 5"):
        _check_input(static, 100)
    # a pan with one failed pair among registered ones is no error (the chain bridges it)
    moving = [first] + [fm(i, PairStatus.OK, tu=20.0) for i in range(1, 4)]
    _check_input([*moving, fm(4, PairStatus.NO_OVERLAP, reason=far)], 100)


def test_blank_video_is_an_error(tmp_path):
    video = write_video(tmp_path / "blank.mp4", np.full((H, W, 3), 128, np.uint8))
    proc = dmpano("build", video, "-o", "out", cwd=tmp_path)
    assert_one_error_line(proc, "blank or without texture")
    assert leftovers(tmp_path, "out") == []


def test_missing_and_unreadable_input(tmp_path):
    proc = dmpano("build", tmp_path / "missing.mp4", "-o", "out", cwd=tmp_path)
    assert_one_error_line(proc, "missing.mp4 does not exist")
    text = tmp_path / "text.mp4"
    text.write_text("not a video\n")
    proc = dmpano("build", text, "-o", "out", cwd=tmp_path)
    assert_one_error_line(proc, "is not a video OpenCV can decode")
    assert leftovers(tmp_path, "out") == []


def test_bad_options_are_named(tmp_path, sweeps):
    proc = dmpano("build", sweeps["partial"], "-o", "out", "--step", "0", cwd=tmp_path)
    assert_one_error_line(proc, "--step: expected an integer >= 1, got 0")
    proc = dmpano("build", sweeps["partial"], "-o", "out", "--band", "2", cwd=tmp_path)
    assert_one_error_line(proc, "--band: expected an integer >= 8, got 2")
    proc = dmpano("build", sweeps["partial"], "-o", "out", "--block-size", "2", cwd=tmp_path)
    assert_one_error_line(proc, "--block-size: expected an integer >= 4, got 2")
    assert leftovers(tmp_path, "out") == []


def test_existing_output_refused_then_replaced(tmp_path, sweeps):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("the user's\n")
    proc = dmpano("build", sweeps["partial"], "-o", "out", cwd=tmp_path)
    assert_one_error_line(proc, "out exists; pass --force to replace it")
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    # --force replaces only a bundle or an empty folder, never the user's own files
    proc = dmpano("build", sweeps["partial"], "-o", "out", "--force", cwd=tmp_path)
    assert_one_error_line(proc, "refusing to replace out: it is neither empty nor a dmpano bundle")
    assert (out / "keep.txt").read_text() == "the user's\n"
    (out / "keep.txt").unlink()
    for _ in range(2):  # the empty folder, then the bundle written into it
        proc = dmpano("build", sweeps["partial"], "-o", "out", "--force", "--quiet", cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        assert proc.stderr == ""
        assert Bundle.open(out).manifest["panorama"]["wraps"] is False
        assert leftovers(tmp_path, "out") == ["out"]


def _interrupt(cmd: list[str], cwd: Path, name: str) -> subprocess.CompletedProcess:
    """Run ``cmd``, send SIGINT once the bundle's temporary folder exists (plus ~0.3 s)."""
    proc = subprocess.Popen(
        cmd,
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # a child of a non-interactive shell may inherit SIGINT ignored: restore it
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 60
    while not any(p.name.startswith(f".{name}.tmp-") for p in cwd.iterdir()):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the build never started writing"
        time.sleep(0.01)
    time.sleep(0.3)
    assert proc.poll() is None, "the build finished before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    return subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr)


@pytest.mark.parametrize("existing", [False, True], ids=["new", "force-over-existing"])
def test_interrupt_leaves_no_bundle(tmp_path, sweeps, existing):
    cmd = [sys.executable, "-m", "dmpano", "build", str(sweeps["closing"]), "-o", "out", *SLOW]
    if existing:
        (tmp_path / "out").mkdir()  # an old bundle (all --force replaces is one, or nothing)
        (tmp_path / "out" / "manifest.json").write_text('{"format": "dmpano-bundle"}\n')
        (tmp_path / "out" / "keep.txt").write_text("the old bundle\n")
        cmd.append("--force")
    proc = _interrupt(cmd, tmp_path, "out")
    assert proc.returncode == EXIT_INTERRUPTED, proc.stderr
    assert other_lines(proc.stderr) == ["dmpano: interrupted"]
    assert "Traceback" not in proc.stderr
    if existing:
        assert leftovers(tmp_path, "out") == ["out"]
        assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["keep.txt", "manifest.json"]
    else:
        assert leftovers(tmp_path, "out") == []


def test_debug_writes_numbered_images_per_stage(tmp_path, sweeps):
    proc = dmpano("build", sweeps["partial"], "-o", "out", "--debug", "dbg", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    motion = sorted(p.name for p in (tmp_path / "dbg" / "1_motion").iterdir())
    assert motion and all(re.fullmatch(r"\d{5}_\d_[a-z_]+\.jpg", n) for n in motion), motion
    assert "00010_1_pair.jpg" in motion
    mosaic = sorted(p.name for p in (tmp_path / "dbg" / "2_mosaic").iterdir())
    assert mosaic == ["10_mosaic_conic.jpg", "20_panorama.jpg"]
    for name in mosaic:
        assert cv2.imread(str(tmp_path / "dbg" / "2_mosaic" / name)) is not None
    assert "dbg" in proc.stderr
    assert Bundle.open(tmp_path / "out").manifest["panorama"]["wraps"] is False


def test_progress_bars_on_a_terminal(tmp_path, sweeps):
    """On a terminal, stderr shows one bar per stage; the summary follows them."""
    master, slave = os.openpty()
    env = {k: v for k, v in os.environ.items() if k not in ("NO_COLOR", "TTY_COMPATIBLE")}
    env.update(TERM="xterm", COLUMNS="120")
    cmd = [sys.executable, "-m", "dmpano", "build", str(sweeps["partial"]), "-o", "out"]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=slave, env=env)
    os.close(slave)
    chunks = []
    try:
        while True:
            ready, _, _ = select.select([master], [], [], 120)
            assert ready, "no output from the build"
            try:
                data = os.read(master, 65536)
            except OSError:  # EIO: the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
    finally:
        os.close(master)
    assert proc.wait(timeout=60) == 0
    assert proc.stdout.read() == b""
    proc.stdout.close()
    text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", b"".join(chunks).decode("utf-8", "replace"))
    frames = len(list(sweeps["partial"].iterdir()))
    assert re.search(rf"motion\s.*{frames}/{frames} frames", text), text
    assert re.search(rf"mosaic\s.*{frames}/{frames} frames", text), text
    assert text.index("mosaic") < text.index("dmpano build")
    assert "partial panorama" in text


# --- options ------------------------------------------------------------------------------


def _build_options() -> set[str]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {s for a in sub.choices["build"]._actions for s in a.option_strings}


def test_every_config_field_is_an_option():
    options = _build_options()
    renamed = mosaic_option_names()
    for f in fields(MotionConfig):
        assert "--" + f.name.replace("_", "-") in options, f.name
    for f in fields(MosaicConfig):
        assert renamed.get(f.name, "--" + f.name.replace("_", "-")) in options, f.name
    # a renamed field is one both configs have: its plain spelling stays the motion one's
    motion_names = {f.name for f in fields(MotionConfig)}
    assert set(renamed) <= motion_names


@dataclass(frozen=True)
class _Toy:
    band: int = field(default=16, metadata={"help": "a band"})

    def __post_init__(self) -> None:
        check_param(self.band >= 8, "band", "an integer >= 8", self.band)


def test_option_names_override_the_spelling():
    parser = argparse.ArgumentParser()
    add_config_options(parser, _Toy, prefix="toy_", option_names={"band": "--mosaic-band"})
    args = parser.parse_args(["--mosaic-band", "12"])
    assert config_from_args(_Toy, args, prefix="toy_") == _Toy(band=12)
    with pytest.raises(SystemExit):
        parser.parse_args(["--band", "12"])
    bad = parser.parse_args(["--mosaic-band", "2"])
    names = {"band": "--mosaic-band"}
    with pytest.raises(ParameterError, match=r"^--mosaic-band: expected an integer >= 8"):
        config_from_args(_Toy, bad, prefix="toy_", option_names=names)


def test_docs_list_every_mosaic_option():
    from dmpano.cli import options_markdown, replace_between_markers

    doc = (Path(__file__).resolve().parents[1] / "docs" / "cli.md").read_text(encoding="utf-8")
    table = options_markdown(MosaicConfig, mosaic_option_names())
    assert replace_between_markers(doc, "mosaic-options", table) == doc, (
        "docs/cli.md: the mosaic options table is out of date; run `make docs`"
    )


def test_a_folder_of_stills_taken_while_turning(tmp_path, sweeps):
    """Stills 15° apart (72% overlap) instead of a video: the turn still closes (at
    192x144, 20° steps leave too few of its 24 blocks in the overlap)."""
    frames = sorted((sweeps["closing"].parent / "frames").glob("*.png"))
    stills = tmp_path / "stills"
    stills.mkdir()
    for k, f in enumerate(frames[::6]):  # 2.5° a frame: every 6th is 15° on
        (stills / f"IMG_{k + 1:04d}.png").write_bytes(f.read_bytes())
    out = tmp_path / "bundle"
    proc = dmpano("build", stills, "-o", out, "--quiet", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    m = Bundle.open(out).manifest
    assert len(m["frames"]) == len(frames[::6])
    assert all(f["status"] == "ok" for f in m["frames"][1:]), [f["reason"] for f in m["frames"]]
    assert m["panorama"]["wraps"] is True
    assert abs(m["panorama"]["focal_px"] / 192.0 - 1) < 0.01
