"""``dmpano encode`` and ``dmpano decode``: a video as its DMP in one ``.dmpv`` file, and
the video rebuilt from it (see :mod:`dmpano.coding.codec`)."""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

from dmpano.cli import add_config_options, command_help, config_from_args
from dmpano.coding.config import RefineConfig
from dmpano.errors import InputError, OutputError

PREFIX = "refine_"
#: the fit's options as users know them
OPTION_NAMES = {"iterations": "--refine", "scale": "--panorama-scale"}


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``dmpano encode`` or ``dmpano decode`` (whichever is being run) and, for
    ``--help``, both."""
    enc = subparsers.add_parser(
        "encode",
        help=command_help("encode"),
        description=(
            "Code a bundle (or a video, built first) as one .dmpv file: the panorama once "
            "(AVIF), each frame's camera (a few bytes), each moving object's sprites as a "
            "small H.264 video. `dmpano decode` rebuilds the video from it."
        ),
    )
    enc.add_argument("input", metavar="INPUT", type=Path, help="a bundle folder, or a video")
    enc.add_argument("-o", "--output", required=True, type=Path, metavar="CLIP.dmpv")
    enc.add_argument("--quality", type=int, default=60, metavar="Q", help="1-100 (default 60)")
    enc.add_argument(
        "--residual",
        type=int,
        default=None,
        metavar="CRF",
        help="add the residual layer (what the DMP misses, coded by x265 at this CRF, "
        "e.g. 28); needs the source video",
    )
    enc.add_argument(
        "--report",
        action="store_true",
        help="print each section's bytes and the rebuilt frames' PSNR/SSIM against the source",
    )
    enc.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    group = enc.add_argument_group(
        "fitting the coded panorama", "see dmpano.coding.config.RefineConfig"
    )
    add_config_options(group, RefineConfig, prefix=PREFIX, option_names=OPTION_NAMES)
    enc.set_defaults(coding="encode")
    dec = subparsers.add_parser(
        "decode",
        help=command_help("decode"),
        description="Rebuild the video of a .dmpv file as an mp4 (H.264) or a folder of PNGs.",
    )
    dec.add_argument("input", metavar="CLIP.dmpv", type=Path)
    dec.add_argument(
        "-o", "--output", required=True, type=Path, metavar="OUT.mp4|FOLDER",
        help="a .mp4 / .mkv file, or a folder for PNG frames",
    )  # fmt: skip
    dec.add_argument(
        "--frames", metavar="A:B", default=None, help="only frames A to B - 1 (positions)"
    )
    dec.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    dec.set_defaults(coding="decode")
    return dec


def _range(text: str | None, n: int) -> tuple[int, int]:
    if text is None:
        return 0, n
    try:
        a, b = (int(v) if v else d for v, d in zip(text.split(":"), (0, n), strict=True))
    except ValueError:
        raise InputError(f"--frames: expected A:B such as 0:30, got {text!r}") from None
    if not 0 <= a < b:
        raise InputError(f"--frames: expected 0 <= A < B, got {text!r}")
    return a, min(b, n)


def run(args: argparse.Namespace) -> int:
    """Run ``dmpano encode`` or ``dmpano decode``."""
    return _encode(args) if args.coding == "encode" else _decode(args)


def _encode(args) -> int:
    from dmpano.bundle import Bundle
    from dmpano.coding.codec import encode_file

    fit = config_from_args(RefineConfig, args, prefix=PREFIX, option_names=OPTION_NAMES)

    def tell(done: int, total: int) -> None:  # a plain line a pass: a pass takes seconds
        print(f"fitting the panorama to the frames: pass {done} of {total}", file=sys.stderr)

    opts = dict(refine=fit, progress=None if args.quiet else tell)
    src = args.input
    if src.is_dir():
        bundle = Bundle.open(src)
        sections = encode_file(bundle, args.output, args.quality, args.residual, **opts)
    else:
        from dmpano.pipeline import build

        with tempfile.TemporaryDirectory(prefix="dmpano-encode-") as tmp:
            bundle = build(src, Path(tmp) / "bundle")
            sections = encode_file(bundle, args.output, args.quality, args.residual, **opts)
            if args.report:
                _report(args, sections, bundle)
                return 0
    if args.report:
        _report(args, sections, bundle)
    elif not args.quiet:
        total = sum(len(s.data) for s in sections)
        print(f"{args.output}: {total:,} bytes, {len(bundle.manifest['frames'])} frames")
    return 0


def _report(args, sections, bundle) -> None:
    from rich.console import Console
    from rich.table import Table

    from dmpano.coding.codec import frames, read_stream
    from dmpano.coding.quality import compare_to_source

    table = Table(title=str(args.output))
    table.add_column("section")
    table.add_column("codec")
    table.add_column("bytes", justify="right")
    for s in sections:
        table.add_row(s.name, s.codec, f"{len(s.data):,}")
    total = args.output.stat().st_size
    table.add_row("whole file", "", f"{total:,}")
    stream = read_stream(args.output)
    score = compare_to_source(frames(stream), bundle)
    if score is not None:
        table.add_row("Y-PSNR / SSIM", "", f"{score[0]:.2f} dB / {score[1]:.4f}")
    else:
        table.add_row("Y-PSNR / SSIM", "", "the source cannot be read")
    Console().print(table)


def _decode(args) -> int:
    from dmpano.coding.codec import frames, read_stream

    stream = read_stream(args.input)
    a, b = _range(args.frames, stream.frame_count)
    out: Path = args.output
    w, h = stream.size
    if out.suffix.lower() in (".mp4", ".mkv", ".mov"):
        _write_video(out, frames(stream, a, b), (w, h), float(stream.header["fps"]))
    else:
        _write_folder(out, frames(stream, a, b), a)
    if not args.quiet:
        print(f"{out}: {b - a} frames {w}x{h}", file=sys.stdout)
    return 0


def _write_video(out: Path, images, size: tuple[int, int], fps: float) -> None:
    """``images`` as an H.264 file ``out``, written under a temporary name first."""
    import cv2

    from dmpano.coding.codec import ACCURATE_RGB, write_raw_frames
    from dmpano.io.atomic import atomic_path

    exe = shutil.which("ffmpeg")
    if exe is None:
        raise OutputError("writing a video needs ffmpeg; install it, or give a folder")
    w, h = size
    if w % 2 == 0 and h % 2 == 0:
        # BT.601 4:2:0 by OpenCV, exact and some 30x faster than ffmpeg's exact rounding
        fmt, convert = ["-pix_fmt", "yuv420p"], []
        images = (cv2.cvtColor(f, cv2.COLOR_BGR2YUV_I420) for f in images)
    else:
        fmt, convert = ["-pix_fmt", "bgr24"], ACCURATE_RGB
    with atomic_path(out) as tmp:
        cmd = [
            exe, "-v", "error", "-y", "-f", "rawvideo", *fmt, "-s", f"{w}x{h}",
            "-r", f"{fps:g}", "-i", "-", *convert, "-c:v", "libx264", "-preset", "veryfast",
            "-crf", "12", "-pix_fmt", "yuv420p", str(tmp),
        ]  # fmt: skip
        write_raw_frames(cmd, images, f"write {out}")


def _write_folder(out: Path, images, first: int) -> None:
    """``images`` as ``out/NNNNN.png``: written in a temporary folder beside ``out``, which
    is renamed to ``out`` once complete (``out`` must not exist, or be empty)."""
    import cv2

    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise OutputError(f"{out} exists and is not an empty folder; remove it or name another")
    if not out.parent.is_dir():
        raise OutputError(f"cannot write {out}: the folder {out.parent} does not exist")
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".dmpano-tmp", dir=out.parent))
    try:
        for t, f in enumerate(images, start=first):
            if not cv2.imwrite(str(tmp / f"{t:05d}.png"), f):
                raise OutputError(f"cannot write the frames into {out.parent} (disk full?)")
        if out.exists():
            out.rmdir()
        tmp.replace(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
