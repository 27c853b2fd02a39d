"""``dmpano motion``: inter-frame motion of a video (or image sequence) to ``motion.json``.

The tuning options are generated from :class:`dmpano.motion.MotionConfig`, so their
names, types, defaults and help come from the dataclass.
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
import json
import math
import time
from collections import Counter
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from dmpano.cli import StageProgress, add_config_options, command_help, config_from_args
from dmpano.errors import ParameterError
from dmpano.io import (
    atomic_write_text,
    check_apart,
    check_output_path,
    make_folder,
    open_frames,
    require_frames,
)
from dmpano.io.frames import hdr_warning, warn_shortfall

#: fewest frames the motion stage accepts (one pair)
MIN_FRAMES = 2

_SELECTION = ("start:", "stop:", "step:")


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``dmpano motion`` on ``subparsers``."""
    from dmpano.motion import MotionConfig

    parser = subparsers.add_parser(
        "motion",
        help=command_help("motion"),
        description=(
            "Register every selected frame to the previous one (pyramid block matching, "
            "robust similarity fit, centre-band refinement, match correction) and write the "
            "motions to a JSON file."
        ),
    )
    parser.add_argument(
        "input",
        metavar="INPUT",
        help="a video file, a folder of images, or a quoted glob pattern such as 'f/*.png'",
    )
    parser.add_argument(
        "-o", "--output", required=True, type=Path, metavar="FILE", help="motion.json to write"
    )
    sel = parser.add_argument_group("frame selection (input frame numbers, like range)")
    sel.add_argument("--start", type=int, default=0, metavar="N", help="first frame (default 0)")
    sel.add_argument("--stop", type=int, default=None, metavar="N", help="end, exclusive")
    sel.add_argument("--step", type=int, default=1, metavar="N", help="use every N-th frame")
    parser.add_argument(
        "-q", "--quiet", action="store_true", help="print nothing on success (errors still)"
    )
    parser.add_argument(
        "--debug", type=Path, default=None, metavar="DIR", help="write debug images to DIR"
    )
    group = parser.add_argument_group(
        "motion parameters",
        "the paper's values for its parameters, dmpano's measured improvements switched on; "
        "see dmpano.motion.MotionConfig (MotionConfig.paper() is the baseline)",
    )
    add_config_options(group, MotionConfig)
    return parser


def run(args: argparse.Namespace) -> int:
    """Run ``dmpano motion``; returns 0 (errors are raised as DmpanoError)."""
    from dmpano.motion import MotionConfig, estimate_motion, motion_to_json

    console = Console(stderr=True, quiet=args.quiet)
    config = config_from_args(MotionConfig, args)
    output = check_output_path(args.output)
    try:
        source = open_frames(args.input, start=args.start, stop=args.stop, step=args.step)
    except ParameterError as exc:  # spell start/stop/step as the options the user typed
        raise ParameterError(f"--{exc}" if str(exc).startswith(_SELECTION) else str(exc)) from None
    check_apart(output, source.inputs())  # motion.json must not replace the video
    frames = require_frames(source, MIN_FRAMES)
    kwargs = {}
    if args.debug is not None:
        kwargs["debug_dir"] = make_folder(args.debug, "--debug")

    t0 = time.perf_counter()
    motions = []
    with StageProgress(console, quiet=args.quiet) as bars:
        # estimate_motion calls it with 1 after every frame
        def advance(n: int) -> None:
            bars.update("motion", n, source.frame_count)

        motions.extend(estimate_motion(frames, config, progress=advance, **kwargs))
    elapsed = time.perf_counter() - t0
    warn_shortfall(source)
    hdr_warning(source)

    doc = motion_to_json(motions, source.info(), config=config)
    text = json.dumps(doc, indent=2, allow_nan=False, default=_json_value)
    atomic_write_text(output, text + "\n")
    if not args.quiet:
        console.print(summary_table(motions, elapsed, output))
    return 0


def _json_value(value: object) -> object:
    """``json.dumps`` fallback for numpy values, enums and paths."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, Path):
        return str(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.asdict(value)
    raise TypeError(f"motion.json: cannot serialise {type(value).__name__}")


def _mean(values: Iterable[float]) -> float:
    vals = [float(v) for v in values]
    vals = [v for v in vals if math.isfinite(v)]
    return sum(vals) / len(vals) if vals else math.nan


def _status_name(status: object) -> str:
    return str(status.value) if isinstance(status, enum.Enum) else str(status)


def summary_stats(motions: list, elapsed: float) -> dict:
    """Figures of the closing summary.

    Parameters
    ----------
    motions : list of FrameMotion
    elapsed : float
        Wall time in seconds.

    Returns
    -------
    dict
        ``frames`` (input frames), ``registered`` (those the frame stride registered),
        ``pairs`` (entries other than ``first``), ``by_status`` (name -> count,
        pairs only), ``ok``, ``corrected``, ``mean_confidence``, ``mean_residual_sad``,
        ``mean_abs_tu`` (the three means over OK pairs; NaN when there are none),
        ``seconds``, ``pairs_per_second``.
    """
    pairs = [m for m in motions if _status_name(m.result.status) != "first"]
    ok = [m.result for m in pairs if m.result.ok]
    by_status = Counter(_status_name(m.result.status) for m in pairs)
    return {
        "frames": len(motions) + sum(len(m.skipped) for m in motions),
        "registered": len(motions),
        "pairs": len(pairs),
        "by_status": dict(sorted(by_status.items(), key=lambda kv: (kv[0] != "ok", kv[0]))),
        "ok": len(ok),
        "corrected": sum(bool(m.result.corrected) for m in pairs),
        "mean_confidence": _mean(r.confidence for r in ok),
        "mean_residual_sad": _mean(r.residual_sad for r in ok),
        "mean_abs_tu": _mean(abs(r.theta.tu) for r in ok),
        "seconds": elapsed,
        "pairs_per_second": len(pairs) / elapsed if elapsed > 0 else math.nan,
    }


def summary_table(motions: list, elapsed: float, output: Path) -> Table:
    """The rich table printed after ``dmpano motion`` (see :func:`summary_stats`)."""
    s = summary_stats(motions, elapsed)

    def num(x: float, fmt: str) -> str:
        return "—" if not math.isfinite(x) else format(x, fmt)

    table = Table(title="dmpano motion", show_header=False, title_justify="left")
    table.add_column(style="bold")
    table.add_column(justify="right")
    frames = str(s["frames"])
    if s["registered"] < s["frames"]:
        frames += f" ({s['registered']} registered)"
    table.add_row("frames", frames)
    table.add_row("pairs OK", f"{s['ok']} / {s['pairs']}")
    others = ", ".join(f"{k} {v}" for k, v in s["by_status"].items() if k != "ok")
    table.add_row("pairs not OK", others or "none")
    table.add_row("corrections fired", str(s["corrected"]))
    table.add_row("mean confidence", num(s["mean_confidence"], ".3f"))
    table.add_row("mean residual SAD", num(s["mean_residual_sad"], ".2f"))
    table.add_row("mean |Tu| (px)", num(s["mean_abs_tu"], ".2f"))
    table.add_row("time", f"{s['seconds']:.2f} s")
    table.add_row("pairs/s", num(s["pairs_per_second"], ".1f"))
    table.add_row("output", str(output))
    return table
