"""``dmpano synth``: render a ground-truth hand-held 360° sweep from a panorama.

Every option's default comes from :class:`dmpano.synth.SweepConfig`; options left off
the command line keep the dataclass default.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

from dmpano.cli import command_help
from dmpano.errors import ParameterError

#: the PANORAMA argument that selects the bundled panorama
BUNDLED = "bundled"

# option -> (SweepConfig field, type, metavar, help)
_OPTIONS: tuple[tuple[str, str, type, str, str], ...] = (
    ("--width", "width", int, "W", "frame width in pixels"),
    ("--height", "height", int, "H", "frame height in pixels"),
    ("--focal", "focal_px", float, "F", "focal length in pixels"),
    ("--fps", "fps", float, "FPS", "frame rate of the video"),
    ("--pan", "pan_deg", float, "DEG", "pan of the sweep before the overlap"),
    ("--overlap", "overlap_deg", float, "DEG", "extra pan past the pan (closure overlap)"),
    ("--pan-speed", "pan_speed_deg", float, "DEG", "mean pan per frame (sets the frame count)"),
    ("--max-pan-speed", "max_pan_deg_per_frame", float, "DEG", "largest pan per frame"),
    ("--tilt", "tilt_deg", float, "DEG", "bound of the pitch wobble (with --wobble drift: range)"),
    ("--roll", "roll_deg", float, "DEG", "bound of the roll wobble (with --wobble drift: range)"),
    (
        "--tilt-return",
        "tilt_return_deg",
        float,
        "DEG",
        "--wobble drift: pitch after the full turn minus frame 0's (default: free walk)",
    ),
    (
        "--roll-return",
        "roll_return_deg",
        float,
        "DEG",
        "--wobble drift: roll after the full turn minus frame 0's (default: free walk)",
    ),
    ("--shake", "shake_deg", float, "DEG", "high-frequency shake inside the wobble"),
    ("--pitch", "base_pitch_deg", float, "DEG", "mean pitch, positive up"),
    ("--start-yaw", "start_yaw_deg", float, "DEG", "yaw of the first frame (default: from --seed)"),
    ("--noise", "noise_sigma", float, "SIGMA", "Gaussian sensor noise, grey levels"),
    ("--drift", "exposure_drift", float, "X", "gain ramps from 1 to 1+X over the sweep"),
    ("--sprites", "n_sprites", int, "N", "moving non-convex sprites"),
    ("--sprite-area", "sprite_max_area_frac", float, "FRAC", "largest sprite area / frame area"),
    (
        "--sprite-speed",
        "sprite_speed_deg",
        float,
        "DEG",
        "every sprite's speed along the azimuth, degrees a frame (default: each 0.2-0.6)",
    ),
    ("--seed", "seed", int, "N", "seed of every random choice"),
)


def _steps(text: str) -> tuple[float, float]:
    """Parse ``MIN:MAX`` (range of the per-frame pan, degrees)."""
    try:
        lo, hi = text.split(":")
        return float(lo), float(hi)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected MIN:MAX such as 0.5:4.5 (degrees of pan per frame), got {text!r}"
        ) from None


def _zoom(text: str) -> tuple[float, float]:
    """Parse ``AT:K`` (fraction of the pan, peak focal scale)."""
    try:
        at, k = text.split(":")
        return float(at), float(k)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected AT:K such as 0.5:2 (fraction of the pan : peak zoom), got {text!r}"
        ) from None


def _texture(text: str) -> tuple[str, float, float, float, float]:
    """Parse ``KIND:LON:LAT:W:H`` (a dynamic texture's kind and box, degrees)."""
    from dmpano.synth.textures import TEXTURE_KINDS

    try:
        kind, *box = text.split(":")
        lon, lat, w, h = (float(v) for v in box)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected KIND:LON:LAT:W:H such as water:20:-20:60:25 (degrees), got {text!r}"
        ) from None
    if kind not in TEXTURE_KINDS:
        raise argparse.ArgumentTypeError(
            f"expected a kind in {', '.join(TEXTURE_KINDS)} before the box, got {kind!r}"
        )
    return kind, lon, lat, w, h


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``dmpano synth`` on ``subparsers``."""
    from dmpano.synth.sweep import VIDEO_CODECS, WOBBLES, SweepConfig

    defaults = {f.name: f.default for f in dataclasses.fields(SweepConfig)}
    parser = subparsers.add_parser(
        "synth",
        help=command_help("synth"),
        description=(
            "Render a synthetic hand-held 360° sweep (exact pinhole views of an "
            "equirectangular panorama: smooth pan, tilt/roll wobble or drift, optional "
            "zooms, exposure drift, sensor noise and moving sprites) and write frames/, "
            "masks/, sweep.mp4, cylinder.png and truth.json to a new folder. The frame "
            "count follows from --pan, --overlap, --pan-speed and the zooms. --hard I "
            "starts from the I-th sweep of the hard hand-held family."
        ),
    )
    parser.add_argument(
        "panorama",
        metavar="PANORAMA",
        help=f"equirectangular image (2:1), or '{BUNDLED}' for the bundled examplepano.jpg",
    )
    parser.add_argument(
        "-o", "--output", required=True, type=Path, metavar="DIR", help="folder to create"
    )
    for opt, field, kind, metavar, text in _OPTIONS:
        shown = "" if defaults[field] is None else f" (default: {defaults[field]})"
        parser.add_argument(
            opt,
            dest=f"cfg_{field}",
            type=kind,
            metavar=metavar,
            default=argparse.SUPPRESS,
            help=text + shown,
        )
    parser.add_argument(
        "--zoom",
        dest="cfg_zoom_segments",
        type=_zoom,
        action="append",
        metavar="AT:K",
        default=argparse.SUPPRESS,
        help="stop at fraction AT of the pan, zoom to K x focal and back (repeatable)",
    )
    parser.add_argument(
        "--texture",
        dest="cfg_dynamic_textures",
        type=_texture,
        action="append",
        metavar="KIND:LON:LAT:W:H",
        default=argparse.SUPPRESS,
        help="a box of the panorama (centre longitude, latitude, width, height in degrees) "
        "whose texture moves though nothing in it is an object: water (ripples, glints) or "
        "foliage (leaves swaying, flickering); repeatable",
    )
    parser.add_argument(
        "--pan-steps",
        dest="cfg_pan_steps",
        type=_steps,
        metavar="MIN:MAX",
        default=argparse.SUPPRESS,
        help="per-frame pan varies over MIN..MAX degrees (needs --max-pan-speed >= MAX; "
        "default: smooth +-30%% around --pan-speed)",
    )
    parser.add_argument(
        "--direction",
        dest="cfg_pan_direction",
        choices=("right", "left"),
        default=argparse.SUPPRESS,
        help="pan direction (default: right; left = yaw decreasing)",
    )
    parser.add_argument(
        "--wobble",
        dest="cfg_wobble",
        choices=WOBBLES,
        default=argparse.SUPPRESS,
        help=f"tilt/roll: bounded sinusoids or a drifting random walk "
        f"(default: {defaults['wobble']})",
    )
    parser.add_argument(
        "--hard",
        dest="hard",
        type=int,
        metavar="I",
        default=None,
        help="start from sweep I of dmpano.synth.hard_family() (drifting 384x288 turn, "
        "246 frames, 0.5-4.5°/frame, odd I pans left); other options override it",
    )
    parser.add_argument(
        "--video",
        choices=VIDEO_CODECS,
        default="ffv1",
        help="sweep.mp4 codec: ffv1 = lossless (default), mp4v = lossy MPEG-4 (~34 dB), "
        "h264 = libx264 yuv420p through ffmpeg, as a phone writes it",
    )
    parser.add_argument(
        "--bitrate",
        metavar="RATE",
        default=None,
        help="--video h264: target bit-rate such as 3.5M or 800k (default: CRF 23)",
    )
    parser.add_argument("--force", action="store_true", help="replace an existing DIR")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


#: fields set by options outside ``_OPTIONS``, for the error messages
_OTHER_FIELDS = (
    ("--zoom", "zoom_segments"),
    ("--texture", "dynamic_textures"),
    ("--pan-steps", "pan_step_min_deg"),
    ("--pan-steps", "pan_step_max_deg"),
    ("--direction", "pan_direction"),
    ("--wobble", "wobble"),
)


def config_from_args(args: argparse.Namespace):
    """The :class:`SweepConfig` of parsed ``args`` (errors name the option)."""
    from dmpano.synth.sweep import SweepConfig, hard_family

    values = {}
    hard = getattr(args, "hard", None)
    if hard is not None:
        if not (isinstance(hard, int) and 0 <= hard < 1000):
            raise ParameterError(f"--hard: expected a sweep index in [0, 999], got {hard!r}")
        values = hard_family(hard + 1)[hard].to_dict()
        values["zoom_segments"] = tuple(tuple(z) for z in values["zoom_segments"])
    for f in dataclasses.fields(SweepConfig):
        if hasattr(args, f"cfg_{f.name}"):
            v = getattr(args, f"cfg_{f.name}")
            values[f.name] = tuple(v) if isinstance(v, list) else v
    if hasattr(args, "cfg_pan_steps"):
        values["pan_step_min_deg"], values["pan_step_max_deg"] = args.cfg_pan_steps
    if "pan_direction" in values and isinstance(values["pan_direction"], str):
        values["pan_direction"] = {"right": 1, "left": -1}[values["pan_direction"]]
    try:
        return SweepConfig(**values)
    except ParameterError as exc:
        msg = str(exc)
        for opt, field, *_ in (*_OPTIONS, *_OTHER_FIELDS):
            if msg.startswith(field + ":"):
                raise ParameterError(opt + msg[len(field) :]) from None
        raise


def run(args: argparse.Namespace) -> int:
    """Write the sweep; print a one-line summary. Returns 0 (errors raise DmpanoError)."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from dmpano.synth import bundled_panorama, write_sweep
    from dmpano.synth.sweep import check_sweep_output

    cfg = config_from_args(args)
    pano = bundled_panorama() if args.panorama == BUNDLED else Path(args.panorama)
    bitrate = getattr(args, "bitrate", None)
    if bitrate is not None and args.video != "h264":
        raise ParameterError(f"--bitrate: expected it only with --video h264, got {bitrate!r}")
    check_sweep_output(pano, args.output, args.force)  # before the progress bar shows
    t0 = time.perf_counter()
    if args.quiet:
        truth = write_sweep(
            pano, args.output, cfg, force=args.force, video=args.video, bitrate=bitrate
        )
    else:
        with Progress(
            "[progress.description]{task.description}",
            BarColumn(),
            MofNCompleteColumn(),
            TimeRemainingColumn(),
            console=Console(stderr=True),
            transient=True,
        ) as bar:
            task = bar.add_task("synth", total=None)

            def step(done: int, total: int) -> None:
                bar.update(task, completed=done, total=total)

            truth = write_sweep(
                pano,
                args.output,
                cfg,
                force=args.force,
                video=args.video,
                progress=step,
                bitrate=bitrate,
            )
    dt = time.perf_counter() - t0
    extras = []
    if truth.zoom_segments:
        extras.append(f"{len(truth.zoom_segments)} zoom")
    if truth.sprites:
        extras.append(f"{len(truth.sprites)} sprites")
    if truth.video:
        db = truth.video.get("psnr_db")
        q = "lossless" if truth.video.get("lossless") else f"{db:.1f} dB" if db else "?"
        extras.append(f"sweep.mp4 {truth.video['fourcc']} {q}")
    pan = float(truth.yaw_deg[-1] - truth.yaw_deg[0])
    side = "" if cfg.pan_direction == 1 else " left"
    if cfg.wobble == "drift":
        extras.insert(0, f"drift tilt {cfg.tilt_deg:.1f}° roll {cfg.roll_deg:.1f}°")
    head = f"synth: {truth.n_frames} frames {truth.width}x{truth.height} f={cfg.focal_px:g}px, "
    tail = f" -> {args.output} ({dt:.1f} s)"
    print(head + f"{abs(pan):.0f}° pan{side}" + "".join(f", {e}" for e in extras) + tail)
    return 0
