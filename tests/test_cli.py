"""The dmpano command line: error handling (as a subprocess) and option generation."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path

import cv2
import numpy as np
import pytest

from cli_helpers import assert_one_error_line
from dmpano import __version__
from dmpano.cli import (
    EXIT_INTERRUPTED,
    add_config_options,
    config_from_args,
    one_line,
    run_command,
)
from dmpano.errors import InputError, ParameterError, check_param

W, H = 160, 120


def dmpano(*args: str | Path, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "dmpano", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def write_video(path: Path, n: int, *, shift: int = 4, fourcc: str = "mp4v") -> Path:
    """``n`` frames of a smooth random texture moving ``shift`` px left per frame."""
    rng = np.random.default_rng(1)
    tex = cv2.GaussianBlur(rng.integers(0, 256, (H, 2 * W, 3), dtype=np.uint8), (0, 0), 2)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 25.0, (W, H))
    assert writer.isOpened(), "test setup: VideoWriter could not open"
    for i in range(n):
        writer.write(np.ascontiguousarray(np.roll(tex, -shift * i, axis=1)[:, :W]))
    writer.release()
    return path


def write_image(path: Path, size=(W, H)) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), np.full((size[1], size[0], 3), 128, np.uint8))
    return path


def _bad_inputs(tmp: Path) -> dict[str, tuple[Path, str]]:
    """name -> (INPUT, a fragment the error line must contain)."""
    text = tmp / "text.mp4"
    text.write_text("not a video\n")
    empty = tmp / "empty"
    empty.mkdir()
    mixed = tmp / "mixed"
    write_image(mixed / "f1.png")
    write_image(mixed / "f2.png", (80, 60))
    corrupt = tmp / "corrupt"
    write_image(corrupt / "f1.png")
    (corrupt / "f2.png").write_bytes(b"\x89PNG\r\n\x1a\nbroken")
    return {
        "missing": (tmp / "missing.mp4", "missing.mp4 does not exist"),
        "text_as_mp4": (text, "is not a video OpenCV can decode"),
        "zero_frame_mp4": (write_video(tmp / "zero.mp4", 0), "is not a video OpenCV can decode"),
        "zero_frame_avi": (write_video(tmp / "zero.avi", 0, fourcc="MJPG"), "has 0 frames"),
        "one_frame": (write_video(tmp / "one.mp4", 1), "only 1 frame"),
        "empty_folder": (empty, "contains no images"),
        "mixed_sizes": (mixed, "f2.png is 80x60"),
        "corrupt_image": (corrupt, "f2.png is corrupt"),
    }


BAD = [
    "missing",
    "text_as_mp4",
    "zero_frame_mp4",
    "zero_frame_avi",
    "one_frame",
    "empty_folder",
    "mixed_sizes",
    "corrupt_image",
]


@pytest.mark.parametrize("case", BAD)
def test_bad_input_is_one_error_line_and_no_output(tmp_path, case):
    spec, fragment = _bad_inputs(tmp_path)[case]
    out = tmp_path / "out"
    out.mkdir()
    proc = dmpano("motion", spec, "-o", out / "motion.json", cwd=tmp_path)
    assert_one_error_line(proc, fragment)
    assert list(out.iterdir()) == []


def test_bad_output_folder(tmp_path):
    video = write_video(tmp_path / "v.mp4", 3)
    proc = dmpano("motion", video, "-o", tmp_path / "no" / "motion.json", cwd=tmp_path)
    assert_one_error_line(proc, "does not exist; create it")


def test_bad_parameter_names_the_option(tmp_path):
    video = write_video(tmp_path / "v.mp4", 3)
    proc = dmpano("motion", video, "-o", "m.json", "--block-size", "2", cwd=tmp_path)
    assert_one_error_line(proc, "--block-size: expected an integer >= 4, got 2")
    proc = dmpano("motion", video, "-o", "m.json", "--step", "0", cwd=tmp_path)
    assert_one_error_line(proc, "--step: expected an integer >= 1, got 0")
    assert not (tmp_path / "m.json").exists()


def test_version(tmp_path):
    proc = dmpano("--version", cwd=tmp_path)
    assert proc.returncode == 0
    assert proc.stdout.strip() == f"dmpano {__version__}"


def test_motion_quiet_writes_json_and_prints_nothing(tmp_path):
    video = write_video(tmp_path / "v.mp4", 5)
    proc = dmpano("motion", video, "-o", "motion.json", "--quiet", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "" and proc.stderr == ""
    doc = json.loads((tmp_path / "motion.json").read_text())
    assert doc["source"]["kind"] == "video" and doc["source"]["frame_count"] == 5
    frames = doc["frames"]
    assert [f["index"] for f in frames] == [0, 1, 2, 3, 4]
    assert frames[0]["status"] == "first"
    for f in frames[1:]:
        assert f["status"] == "ok"
        # content moves 4 px left: a current pixel (x, y) is at (x + 4, y) in the previous
        assert f["to_prev"][0][2] == pytest.approx(4.0, abs=0.5)
        assert f["to_prev"][1][2] == pytest.approx(0.0, abs=0.5)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["motion.json", "v.mp4"]


def test_motion_summary_and_selection(tmp_path):
    video = write_video(tmp_path / "v.mp4", 7, shift=2)
    proc = dmpano("motion", video, "-o", "m.json", "--step", "2", "--stop", "6", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == ""
    for label in ("frames", "pairs OK", "2 / 2", "corrections fired", "mean |Tu|", "m.json"):
        assert label in proc.stderr
    doc = json.loads((tmp_path / "m.json").read_text())
    assert [f["index"] for f in doc["frames"]] == [0, 2, 4]
    assert doc["source"]["step"] == 2 and doc["source"]["stop"] == 6
    assert doc["frames"][1]["to_prev"][0][2] == pytest.approx(4.0, abs=0.5)


# --- in-process: error mapping ---------------------------------------------------------------


def test_run_command_maps_errors(capsys):
    def fails(args):
        raise InputError("line one\nline two")

    assert run_command(fails, argparse.Namespace()) == 2
    assert capsys.readouterr().err == "dmpano: error: line one line two\n"

    def interrupted(args):
        raise KeyboardInterrupt

    assert run_command(interrupted, argparse.Namespace()) == EXIT_INTERRUPTED == 130
    assert capsys.readouterr().err == "dmpano: interrupted\n"

    def bug(args):
        raise RuntimeError("a real bug")

    with pytest.raises(RuntimeError, match="a real bug"):
        run_command(bug, argparse.Namespace())
    assert run_command(lambda args: None, argparse.Namespace()) == 0
    assert one_line(InputError("")) == "InputError"


# --- in-process: options generated from a dataclass -----------------------------------------


class Mode(StrEnum):
    FAST = "fast"
    GOOD = "good"


@dataclass(frozen=True)
class DemoConfig:
    size: int = field(default=16, metadata={"help": "block side (px), 100% square"})
    sigma: float = 1  # annotated float, default written as an int
    flag: bool = True
    off: bool = False
    mode: Mode = Mode.FAST
    pair: tuple[int, int] = (3, 5)
    limit: float | None = None
    name: str = "x"

    def __post_init__(self) -> None:
        check_param(self.size >= 4, "size", "an integer >= 4", self.size)


def _parse(*argv: str) -> tuple[argparse.ArgumentParser, argparse.Namespace]:
    parser = argparse.ArgumentParser(prog="demo", exit_on_error=False)
    parser.add_argument("--step", type=int, default=1)
    exposed = add_config_options(parser, DemoConfig)
    assert exposed == ["size", "sigma", "flag", "off", "mode", "pair", "limit", "name"]
    return parser, parser.parse_args(list(argv))


def test_config_options_defaults_untouched():
    _, args = _parse()
    assert config_from_args(DemoConfig, args) == DemoConfig()
    assert args.step == 1


def test_config_options_parse_every_kind():
    _, args = _parse(
        "--size=32",
        "--sigma=0.5",
        "--no-flag",
        "--off",
        "--mode=GOOD",
        "--pair",
        "7",
        "9",
        "--limit=none",
        "--name=y",
    )
    cfg = config_from_args(DemoConfig, args)
    assert cfg == DemoConfig(
        size=32, sigma=0.5, flag=False, off=True, mode=Mode.GOOD, pair=(7, 9), name="y"
    )
    _, args = _parse("--limit", "2.5")
    assert config_from_args(DemoConfig, args).limit == 2.5


def test_config_options_help_and_validation():
    parser, args = _parse("--size", "2")
    text = parser.format_help()
    assert "--size N" in text and "block side (px), 100% square (default: 16)" in text
    assert "--flag, --no-flag" in text and "--mode {fast,good}" in text
    with pytest.raises(ParameterError, match=r"^--size: expected an integer >= 4, got 2$"):
        config_from_args(DemoConfig, args)


def test_every_motion_config_field_is_an_option():
    from dataclasses import fields

    from dmpano.motion import MotionConfig

    parser = argparse.ArgumentParser()
    exposed = add_config_options(parser, MotionConfig)
    assert exposed == [f.name for f in fields(MotionConfig)]
    cfg = config_from_args(MotionConfig, parser.parse_args(["--no-correction", "--kappa", "4"]))
    assert cfg == MotionConfig(correction=False, kappa=4.0)


def test_docs_list_every_motion_option():
    from dmpano.cli import options_markdown, replace_between_markers
    from dmpano.motion import MotionConfig

    text = (Path(__file__).parents[1] / "docs" / "cli.md").read_text(encoding="utf-8")
    table = options_markdown(MotionConfig)
    assert replace_between_markers(text, "motion-options", table) == text, (
        "docs/cli.md: the motion options table is out of date; run `make docs`"
    )
