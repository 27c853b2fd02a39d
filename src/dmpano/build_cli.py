"""``dmpano build``: a video (or image sequence) to a DMP bundle folder, every stage in one go.

A thin front over :func:`dmpano.pipeline.build`: it parses the options, shows one rich
progress bar per stage (motion, mosaic) on stderr when stderr is a terminal, and prints a
closing summary table read back from the written bundle's manifest. ``--quiet`` prints
nothing on success. The tuning options are generated from
:class:`dmpano.motion.MotionConfig` and :class:`dmpano.mosaic.config.MosaicConfig`.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from collections import Counter
from pathlib import Path

from rich.console import Console
from rich.table import Table

from dmpano.cli import (
    StageProgress,
    add_config_options,
    command_help,
    config_from_args,
    finite_float,
)
from dmpano.errors import ParameterError

#: namespace prefixes of the generated options (``args.motion_block_size`` ...)
MOTION_PREFIX = "motion_"
MOSAIC_PREFIX = "mosaic_"
MULTIRES_PREFIX = "multires_"

#: the stages that report progress, in order
STAGES = ("motion", "mosaic")

_SELECTION = ("start:", "stop:", "step:")


def mosaic_option_names() -> dict[str, str]:
    """Option spellings of the MosaicConfig fields whose name a MotionConfig field also has.

    Such a field is spelled ``--mosaic-NAME`` on ``dmpano build`` (so that both stay
    reachable); every other field keeps its plain ``--name``.

    Returns
    -------
    dict
        Field name -> option string (empty when the two configs share no field name).
    """
    from dmpano.mosaic.config import MosaicConfig
    from dmpano.motion import MotionConfig

    motion = {f.name for f in dataclasses.fields(MotionConfig)}
    shared = [f.name for f in dataclasses.fields(MosaicConfig) if f.name in motion]
    return {name: "--mosaic-" + name.replace("_", "-") for name in shared}


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``dmpano build`` on ``subparsers``.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The ``dmpano`` parser's sub-command registry.

    Returns
    -------
    argparse.ArgumentParser
        The ``build`` parser.
    """
    parser = subparsers.add_parser(
        "build",
        help=command_help("build"),
        description=(
            "Estimate the inter-frame motion, find the frame that closes the circle, "
            "rectify the conic mosaic onto a 360° cylinder (or keep a partial panorama "
            "when the pan never closes) and write a bundle folder: manifest.json, "
            "panorama.jpg, mosaic_conic.jpg and, for a full turn, panorama_equirect.jpg."
        ),
    )
    parser.add_argument(
        "input",
        metavar="INPUT",
        help="a video file, a folder of images, or a quoted glob pattern such as 'f/*.png'",
    )
    parser.add_argument(
        "-o",
        "--output",
        required=True,
        type=Path,
        metavar="OUT",
        help="the bundle folder to create (missing parent folders are created)",
    )
    parser.add_argument("--force", action="store_true", help="replace an existing OUT")
    parser.add_argument(
        "-q", "--quiet", action="store_true", help="print nothing on success (errors still)"
    )
    parser.add_argument(
        "--debug",
        type=Path,
        default=None,
        metavar="DIR",
        help="write numbered per-stage debug images to DIR/1_motion and DIR/2_mosaic",
    )
    sel = parser.add_argument_group("frame selection (input frame numbers, like range)")
    sel.add_argument("--start", type=int, default=0, metavar="N", help="first frame (default 0)")
    sel.add_argument("--stop", type=int, default=None, metavar="N", help="end, exclusive")
    sel.add_argument("--step", type=int, default=1, metavar="N", help="use every N-th frame")
    add_build_options(parser)
    return parser


def add_build_options(parser: argparse.ArgumentParser) -> None:
    """The options of a build's :class:`~dmpano.pipeline.BuildConfig` (frame cache and
    size, then every stage's tuning options), generated from the configs; read back with
    :func:`build_config_from_args`. ``dmpano build`` and ``dmpano batch`` share them."""
    from dmpano.dynamic import ObjectsConfig
    from dmpano.mosaic.config import MosaicConfig
    from dmpano.motion import MotionConfig
    from dmpano.pipeline import BuildConfig

    parser.add_argument(
        "--frame-cache-mb",
        type=finite_float,
        default=BuildConfig.frame_cache_mb,
        metavar="MB",
        help="decoded frames kept in memory for the later passes, so that they are not "
        f"decoded again (default {BuildConfig.frame_cache_mb:g} MiB; 0 keeps none)",
    )
    parser.add_argument(
        "--frame-spill-mb",
        type=finite_float,
        default=BuildConfig.frame_spill_mb,
        metavar="MB",
        help="decoded frames past --frame-cache-mb written to an unnamed temporary file "
        "(in TMPDIR) that the later passes read back instead of decoding again (default "
        f"{BuildConfig.frame_spill_mb:g} MiB, at most half the free space there; 0 writes none)",
    )
    parser.add_argument(
        "--frame-max-side",
        type=int,
        default=BuildConfig.frame_max_side,
        metavar="PX",
        help="frames whose longer side exceeds this are read shrunk to it for the whole "
        f"build, bounding the panorama's size and memory (default {BuildConfig.frame_max_side}"
        "; 0 reads them as they are)",
    )
    parser.add_argument(
        "--max-texture-px",
        type=int,
        default=BuildConfig.max_texture_px,
        metavar="PX",
        help="widest panorama_equirect.jpg, the plain 360° image a WebGL viewer loads as one "
        f"texture (default {BuildConfig.max_texture_px}; a wider panorama is shrunk for it, "
        "its tiles keep the full resolution; 0: never shrunk)",
    )
    motion = parser.add_argument_group(
        "motion parameters",
        "inter-frame registration, as for `dmpano motion`; see dmpano.motion.MotionConfig",
    )
    add_config_options(motion, MotionConfig, prefix=MOTION_PREFIX)
    mosaic = parser.add_argument_group(
        "mosaic parameters",
        "strips, head-tail closure and background; see dmpano.mosaic.config.MosaicConfig",
    )
    add_config_options(
        mosaic, MosaicConfig, prefix=MOSAIC_PREFIX, option_names=mosaic_option_names()
    )
    from dmpano.multires import MultiresConfig

    multires = parser.add_argument_group(
        "multi-resolution parameters",
        "zoom segments and zooming hot spots (§5); see dmpano.multires.MultiresConfig",
    )
    add_config_options(multires, MultiresConfig, prefix=MULTIRES_PREFIX)
    objects = parser.add_argument_group(
        "moving-object parameters",
        "detection, contours, sprites and the dynamic mosaic (§4; --no-objects skips the "
        "stage); see dmpano.dynamic.ObjectsConfig",
    )
    add_config_options(
        objects, ObjectsConfig, prefix=OBJECTS_PREFIX, option_names=objects_option_names()
    )


def build_config_from_args(args: argparse.Namespace):
    """The :class:`~dmpano.pipeline.BuildConfig` of the options :func:`add_build_options`
    added."""
    from dmpano.dynamic import ObjectsConfig
    from dmpano.mosaic.config import MosaicConfig
    from dmpano.motion import MotionConfig
    from dmpano.multires import MultiresConfig
    from dmpano.pipeline import BuildConfig

    return BuildConfig(
        motion=config_from_args(MotionConfig, args, prefix=MOTION_PREFIX),
        mosaic=config_from_args(
            MosaicConfig, args, prefix=MOSAIC_PREFIX, option_names=mosaic_option_names()
        ),
        multires=config_from_args(MultiresConfig, args, prefix=MULTIRES_PREFIX),
        objects=config_from_args(
            ObjectsConfig, args, prefix=OBJECTS_PREFIX, option_names=objects_option_names()
        ),
        frame_cache_mb=args.frame_cache_mb,
        frame_spill_mb=args.frame_spill_mb,
        frame_max_side=args.frame_max_side,
        max_texture_px=args.max_texture_px,
    )


#: namespace prefix of the ObjectsConfig options
OBJECTS_PREFIX = "objects_"


def objects_option_names() -> dict[str, str]:
    """Option spellings of the ObjectsConfig fields: ``--objects`` / ``--no-objects`` for
    ``enabled``, ``--objects-NAME`` for the others (several names, such as ``max_iter``,
    are also motion options)."""
    from dmpano.dynamic import ObjectsConfig

    names = {
        f.name: "--objects-" + f.name.replace("_", "-") for f in dataclasses.fields(ObjectsConfig)
    }
    names["enabled"] = "--objects"
    return names


def run(args: argparse.Namespace) -> int:
    """Run ``dmpano build``.

    Parameters
    ----------
    args : argparse.Namespace
        As parsed by the parser of :func:`add_parser`.

    Returns
    -------
    int
        0 (a partial panorama included); errors are raised as DmpanoError.
    """
    from dmpano.pipeline import build

    console = Console(stderr=True, quiet=args.quiet)
    config = build_config_from_args(args)
    bars = StageProgress(console, quiet=args.quiet)
    t0 = time.perf_counter()
    try:
        with bars:
            bundle = build(
                args.input,
                args.output,
                config,
                force=args.force,
                start=args.start,
                stop=args.stop,
                step=args.step,
                progress=bars.update,
                debug_dir=args.debug,
            )
    except ParameterError as exc:  # spell start/stop/step as the options the user typed
        if str(exc).startswith(_SELECTION):
            raise ParameterError(f"--{exc}") from None
        raise
    elapsed = time.perf_counter() - t0
    if not args.quiet:
        stats = summary_stats(bundle.manifest, elapsed, bundle.path, args.debug)
        console.print(summary_table(stats))
        if not stats["wraps"]:
            line = partial_line(stats["span_words"])
            console.print(line, soft_wrap=True, highlight=False)
    return 0


def partial_line(span: str) -> str:
    """The one line printed after the summary of a pan that never closes the circle;
    ``span`` as :func:`dmpano.bundle.manifest.span_words` says it."""
    return f"partial panorama: the pan covers {span}, it never closes the circle"


def summary_stats(
    manifest: dict, elapsed: float, bundle_path: Path, debug_dir: Path | None = None
) -> dict:
    """Figures of the closing summary, from the written bundle's manifest.

    Parameters
    ----------
    manifest : dict
        The bundle's ``manifest.json``.
    elapsed : float
        Wall time of the whole build in seconds.
    bundle_path : Path
        The bundle folder.
    debug_dir : Path, optional
        The ``--debug`` folder, listed with the outputs.

    Returns
    -------
    dict
        ``frames``, ``registered`` (frames registered: the others' cameras were
        interpolated by the frame stride), ``pairs``, ``ok``, ``not_ok`` (status -> count
        over the pairs that failed), ``wraps``, ``span_deg``, ``closing_frame`` (input
        frame number or None),
        ``residual_before_px``, ``residual_after_px`` (None when unknown),
        ``panorama_size`` ((width, height)), ``focal_px``, ``focal_assumed``,
        ``zoom_spots`` ((first, last, [level scales]) per spot), ``seconds`` (stage ->
        seconds), ``total_seconds``, ``frames_per_second``,
        ``outputs`` (paths written: the bundle folder, its files, the debug folder).
    """
    frames = manifest["frames"]
    from dmpano.bundle.manifest import INTERPOLATED

    # the pairs registered: the first frame and those the frame stride interpolated are none
    statuses = [f["status"] for f in frames if f["status"] not in ("first", INTERPOLATED)]
    pano = manifest["panorama"]
    closure = pano["closure"]
    outputs = [bundle_path, bundle_path / "manifest.json", bundle_path / pano["image"]]
    outputs.append(bundle_path / pano["mosaic"]["image"])
    if pano["equirect"] is not None:
        outputs.append(bundle_path / pano["equirect"]["image"])
    objects = manifest["objects"]
    if objects.get("dynamic_mosaic"):
        outputs.append(bundle_path / objects["dynamic_mosaic"])
    if objects["tracks"]:
        outputs.append(bundle_path / "objects")
    if manifest["zoom_spots"]:
        outputs.append(bundle_path / "zoom")
    if (bundle_path / "report.html").is_file():
        outputs.append(bundle_path / "report.html")
    if debug_dir is not None:
        outputs.append(Path(debug_dir))
    from dmpano.bundle.manifest import span_words

    return {
        "frames": len(frames),
        "registered": len(statuses) + 1,
        "pairs": len(statuses),
        "ok": statuses.count("ok"),
        "not_ok": dict(sorted(Counter(s for s in statuses if s != "ok").items())),
        "wraps": bool(pano["wraps"]),
        "span_deg": float(pano["span_deg"]),
        "span_words": span_words(pano),
        "closing_frame": closure["frame"],
        "residual_before_px": closure["residual_before_px"],
        "residual_after_px": closure["residual_after_px"],
        "panorama_size": (int(pano["width"]), int(pano["height"])),
        "focal_px": float(pano["focal_px"]),
        "focal_assumed": bool(pano["focal_assumed"]),
        "tracks": [
            (t["id"], t["frames"][0]["index"], t["frames"][-1]["index"]) for t in objects["tracks"]
        ],
        "zoom_spots": [
            (z["first"], z["last"], [lv["scale"] for lv in z["levels"]])
            for z in manifest["zoom_spots"]
        ],
        "seconds": dict(manifest["build"]["seconds_per_stage"]),
        "total_seconds": elapsed,
        "frames_per_second": len(frames) / elapsed if elapsed > 0 else math.nan,
        "outputs": outputs,
    }


def summary_table(stats: dict) -> Table:
    """The rich table printed after ``dmpano build`` (see :func:`summary_stats`)."""

    def px(x: float | None) -> str:
        return "—" if x is None or not math.isfinite(x) else f"{x:.2f}"

    table = Table(title="dmpano build", show_header=False, title_justify="left")
    table.add_column(style="bold")
    table.add_column()
    frames = str(stats["frames"])
    if stats["registered"] < stats["frames"]:
        frames += f" ({stats['registered']} registered, the rest interpolated)"
    table.add_row("frames", frames)
    table.add_row("pairs OK", f"{stats['ok']} / {stats['pairs']}")
    others = ", ".join(f"{k} {v}" for k, v in stats["not_ok"].items())
    table.add_row("pairs not OK", others or "none")
    table.add_row("span (deg)", f"{stats['span_deg']:.1f}")
    table.add_row("wraps", "yes" if stats["wraps"] else "no")
    closing = stats["closing_frame"]
    table.add_row("closing frame", "none" if closing is None else str(closing))
    table.add_row("closure residual before (px)", px(stats["residual_before_px"]))
    table.add_row("closure residual after (px)", px(stats["residual_after_px"]))
    width, height = stats["panorama_size"]
    table.add_row("panorama size", f"{width} x {height}")
    focal = f"{stats['focal_px']:.1f} px"
    if stats["focal_assumed"]:
        focal += " (not measured by a closure)"
    table.add_row("equivalent focal length", focal)
    spots = [
        f"frames {a}-{b}, levels " + " ".join(f"x{s:.2f}" for s in scales)
        for a, b, scales in stats.get("zoom_spots", [])
    ]
    table.add_row("zoom spots", "\n".join(spots) or "none")
    tracks = stats.get("tracks", [])
    moving = f"{len(tracks)} tracks: " + ", ".join(f"#{i} frames {a}-{b}" for i, a, b in tracks[:6])
    if len(tracks) > 6:
        moving += ", ..."
    table.add_row("moving objects", moving if tracks else "none")
    for stage, seconds in stats["seconds"].items():
        table.add_row(f"time: {stage}", f"{seconds:.2f} s")
    # what no stage timed, so that the rows add up to the total
    other = stats["total_seconds"] - sum(stats["seconds"].values())
    if other >= 0.005:
        table.add_row("time: other (opening, checks, rename)", f"{other:.2f} s")
    table.add_row("time: total", f"{stats['total_seconds']:.2f} s")
    fps = stats["frames_per_second"]
    table.add_row("frames/s", "—" if not math.isfinite(fps) else f"{fps:.1f}")
    for i, path in enumerate(stats["outputs"]):
        table.add_row("outputs" if i == 0 else "", str(path))
    return table
