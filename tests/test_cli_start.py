"""The command line's start and its logs (issue 14): ``dmpano --help`` loads no stage (no
NumPy, OpenCV, SciPy), a command loads only what it needs, progress goes out as plain lines
when standard error is not a terminal, and the closing table's times add up to the total."""

from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from rich.console import Console

from dmpano.build_cli import summary_table
from dmpano.cli import COMMANDS, StageProgress, build_parser

SRC = Path(__file__).resolve().parents[1] / "src"

#: modules the top-level help must not load (each costs 0.1-0.7 s to import)
HEAVY = ("numpy", "cv2", "scipy", "dask", "dmpano.pipeline", "rich.progress")

PROBE = """
import json, sys
from dmpano.cli import main
try:
    main(sys.argv[1:])
except SystemExit:
    pass
print(json.dumps(sorted(sys.modules)), file=sys.stderr)
"""


def loaded_by(*argv: str) -> set[str]:
    """The modules a fresh ``dmpano ARGV`` process has loaded when it ends."""
    proc = subprocess.run(
        [sys.executable, "-c", PROBE, *argv],
        env={**os.environ, "PYTHONPATH": str(SRC)},
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    return set(json.loads(proc.stderr.splitlines()[-1]))


def _commands(parser: argparse.ArgumentParser) -> dict[str, str]:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {a.dest: a.help for a in sub._choices_actions}


def test_top_level_help_loads_no_stage():
    loaded = loaded_by("--help")
    assert not loaded & set(HEAVY), sorted(loaded & set(HEAVY))
    assert not any(m.startswith("dmpano.") and m.endswith("cli") for m in loaded - {"dmpano.cli"})


def test_motion_loads_neither_scipy_nor_the_pipeline():
    loaded = loaded_by("motion", "--help")
    assert {"numpy", "cv2"} <= loaded  # what registration needs
    assert not loaded & {"scipy", "dask", "dmpano.pipeline", "dmpano.synth.camera"}


def test_the_light_listing_is_the_full_one():
    full = build_parser()
    light = build_parser(["--help"])
    assert _commands(light) == _commands(full)
    assert list(_commands(full)) == list(COMMANDS)  # the table lists every command, in order
    assert light.format_help() == full.format_help()


@pytest.mark.parametrize("argv", [["export", "--help"], ["view", "x"], ["nope"], []])
def test_the_chosen_command_gets_its_options(argv):
    parser = build_parser(argv)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    chosen = argv[0] if argv else None
    for name, subparser in sub.choices.items():
        has_options = any(a.option_strings for a in subparser._actions)
        # view and export share a module: both get their options
        expect = chosen in COMMANDS and COMMANDS[name][0] == COMMANDS[chosen][0]
        assert has_options == expect, name


def test_an_unknown_command_is_one_error_line(capsys):
    from dmpano.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["bulid", "x"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "invalid choice: 'bulid'" in err[0] and "'build'" in err[0]


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def plain_progress(**kwargs) -> tuple[StageProgress, io.StringIO, Clock]:
    out = io.StringIO()
    clock = Clock()
    console = Console(file=out, force_terminal=False)
    return StageProgress(console, clock=clock, **kwargs), out, clock


def test_plain_progress_lines_when_stderr_is_not_a_terminal():
    bars, out, clock = plain_progress(quiet=False, interval=5.0)
    with bars:
        bars.update("motion", 0, 100)
        for _ in range(100):
            clock.now += 0.125  # 8 frames/s, exact in binary: the lines fall on whole seconds
            bars.update("motion", 1, 100)
        bars.update("closure", 0, None)
        clock.now += 2.5
        bars.update("mosaic", 0, 100)
        clock.now += 1.0
        bars.update("mosaic", 100, 100)
    lines = out.getvalue().splitlines()
    assert lines[0] == "dmpano: motion: started, 100 frames"
    ticks = [ln for ln in lines if "frames/s," in ln]  # every 5 s of the 12.5 s
    assert ticks == [
        "dmpano: motion: 40 / 100 frames, 8.0 frames/s, 5.0 s",
        "dmpano: motion: 80 / 100 frames, 8.0 frames/s, 10.0 s",
    ]
    assert "dmpano: motion: done, 100 frames in 12.5 s (8.0 frames/s)" in lines
    assert "dmpano: closure: started" in lines
    assert "dmpano: closure: done in 2.5 s" in lines
    assert lines[-1] == "dmpano: mosaic: done, 100 frames in 1.0 s (100.0 frames/s)"


def test_quiet_progress_writes_nothing():
    bars, out, _ = plain_progress(quiet=True)
    with bars:
        bars.update("motion", 5, 10)
    assert out.getvalue() == ""


def test_no_done_line_after_an_error():
    bars, out, _ = plain_progress(quiet=False)
    with pytest.raises(RuntimeError), bars:
        bars.update("motion", 3, 10)
        raise RuntimeError("stopped")
    assert "done" not in out.getvalue()


def test_closing_table_times_add_up_to_the_total():
    stats = {
        "frames": 10, "registered": 10, "pairs": 9, "ok": 9, "not_ok": {}, "span_deg": 360.0,
        "wraps": True,
        "closing_frame": 9, "residual_before_px": 3.0, "residual_after_px": 0.1,
        "panorama_size": (100, 20), "focal_px": 50.0, "focal_assumed": False,
        "seconds": {"motion": 1.0, "closure": 0.5}, "total_seconds": 2.0,
        "frames_per_second": 5.0, "outputs": [],
    }  # fmt: skip
    out = io.StringIO()
    Console(file=out, width=200).print(summary_table(stats))
    rows = {
        cells[0]: cells[1]
        for line in out.getvalue().splitlines()
        if len(cells := [c.strip() for c in line.strip("│ ").split("│")]) == 2
    }
    assert rows["time: other (opening, checks, rename)"] == "0.50 s"
    times = [float(v.split()[0]) for k, v in rows.items() if k.startswith("time:")]
    assert sum(times[:-1]) == pytest.approx(times[-1])  # the last row is the total
