"""``dmpano hotspot add | list | remove BUNDLE ...``: the authored hot spots of a bundle.

A thin front over :mod:`dmpano.bundle.hotspots`. Every change reads ``hotspots.json``
(which must be valid), applies the change, validates the whole file and writes it
atomically: a refused change leaves the file as it was. See ``docs/tours.md``.
"""

from __future__ import annotations

import argparse
import filecmp
import shutil
import sys
from pathlib import Path

from dmpano.cli import command_help
from dmpano.errors import InputError, ParameterError

from .jsonfile import ID_PATTERN, is_http_url, slug, unique_id

_AUDIO = {".mp3", ".wav", ".ogg", ".oga", ".m4a", ".aac", ".flac", ".opus"}
_VIDEO = {".mp4", ".webm", ".mov", ".mkv", ".ogv", ".m4v", ".avi"}


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``dmpano hotspot`` (with its actions add, list, remove) on ``subparsers``."""
    parser = subparsers.add_parser(
        "hotspot",
        help=command_help("hotspot"),
        description=(
            "The authored hot spots of a bundle's panorama (BUNDLE/hotspots.json, §6 of the "
            "paper): a link to a web site, an audio or video clip, or a travel link to "
            "another panorama of a tour."
        ),
    )
    actions = parser.add_subparsers(dest="hotspot_action", metavar="ACTION", required=True)

    add = actions.add_parser(
        "add",
        help="add a hot spot",
        description=(
            "Add one hot spot. Its kind follows from the option given: --url (link), "
            "--media (media) or --target (travel). Place it with --at X,Y (panorama "
            "pixels) or --yaw DEG [--pitch DEG]."
        ),
    )
    add.add_argument("bundle", metavar="BUNDLE", help="the bundle folder")
    what = add.add_mutually_exclusive_group(required=True)
    what.add_argument("--url", metavar="URL", help="a link to this http(s) URL")
    what.add_argument(
        "--media",
        metavar="FILE",
        help="an audio/video clip: a file (copied into BUNDLE/media/) or an http(s) URL",
    )
    what.add_argument("--target", metavar="ID", help="a travel link to this panorama of the tour")
    where = add.add_mutually_exclusive_group(required=True)
    where.add_argument("--at", metavar="X,Y", help="position in panorama pixels")
    where.add_argument("--yaw", metavar="DEG", type=float, help="direction (see docs/tours.md)")
    add.add_argument(
        "--pitch", metavar="DEG", type=float, help="with --yaw: degrees up (default 0)"
    )
    add.add_argument("--id", metavar="ID", help="id (default: from the title, or the kind)")
    add.add_argument("--title", metavar="TEXT", help="title shown by the viewer (default: id)")
    add.add_argument("--description", metavar="TEXT", default="", help="plain-text description")
    add.add_argument(
        "--media-type",
        choices=("audio", "video"),
        help="with --media: audio or video (default: from the file's extension)",
    )
    add.add_argument(
        "--target-yaw", metavar="DEG", type=float, help="with --target: initial yaw on arrival"
    )
    add.add_argument(
        "--tour",
        metavar="TOUR_DIR",
        help="check --target against this tour's panorama ids",
    )
    add.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")

    ls = actions.add_parser("list", help="list the hot spots", description="List the hot spots.")
    ls.add_argument("bundle", metavar="BUNDLE", help="the bundle folder")

    rm = actions.add_parser(
        "remove", help="remove a hot spot", description="Remove the hot spot ID."
    )
    rm.add_argument("bundle", metavar="BUNDLE", help="the bundle folder")
    rm.add_argument("id", metavar="ID", help="the hot spot's id")
    rm.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    return parser


def run(args: argparse.Namespace) -> int:
    """Run ``dmpano hotspot ACTION``; returns the exit code."""
    return {"add": _add, "list": _list, "remove": _remove}[args.hotspot_action](args)


def table_console(stderr: bool = False):
    """A rich console for the tables; wide when not a terminal, so that a pipe or a file
    gets whole rows rather than cells folded at 80 columns."""
    from rich.console import Console

    stream = sys.stderr if stderr else sys.stdout
    width = None if stream.isatty() else 200
    return Console(file=stream, width=width, soft_wrap=False)


def parse_xy(text: str, option: str) -> list[float]:
    """``"X,Y"`` -> ``[x, y]``, or ParameterError naming ``option``."""
    import math

    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise ParameterError(f"{option}: expected X,Y such as 120,45.5, got {text!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ParameterError(f"{option}: expected finite numbers, got {text!r}")
    return [x, y]


def check_id(text: str, option: str = "--id") -> str:
    """``text`` if it is a valid id, else ParameterError naming ``option``."""
    if not ID_PATTERN.match(text):
        raise ParameterError(
            f"{option}: expected an id of lower-case letters, digits, '-' and '_' (at most "
            f"64, starting with a letter or digit), got {text!r}"
        )
    return text


def _position(args: argparse.Namespace, panorama: dict) -> list[float]:
    from .yaw import pitch_to_y, yaw_to_x

    if args.at is not None:
        if args.pitch is not None:
            raise ParameterError("--pitch: only with --yaw (--at gives the row itself)")
        return parse_xy(args.at, "--at")
    pitch = 0.0 if args.pitch is None else args.pitch
    if not -90 < pitch < 90:
        raise ParameterError(f"--pitch: expected degrees in (-90, 90), got {pitch}")
    return [float(yaw_to_x(panorama, args.yaw)), float(pitch_to_y(panorama, pitch))]


def _media_entry(args: argparse.Namespace, root: Path) -> tuple[str, str, Path | None]:
    """(media value, media type, source file to copy or None) of ``--media``."""
    from .hotspots import MEDIA_DIR

    text = args.media
    if "://" in text or text.lower().startswith(("javascript:", "data:")):
        if not is_http_url(text):
            raise ParameterError(f"--media: expected a file or an http(s) URL, got {text!r}")
        value, src, suffix = text, None, Path(text.split("?")[0]).suffix.lower()
    else:
        src = Path(text)
        if not src.is_file():
            raise InputError(f"--media: {src} does not exist or is not a file; check the path")
        suffix = src.suffix.lower()
        try:
            value = src.resolve().relative_to(root.resolve()).as_posix()
            src = None  # already inside the bundle
        except ValueError:
            name = slug(src.stem, "clip") + suffix
            value = f"{MEDIA_DIR}/{name}"
            dest = root / value
            n = 2
            while dest.exists() and not filecmp.cmp(dest, src, shallow=False):
                value = f"{MEDIA_DIR}/{slug(src.stem, 'clip')}-{n}{suffix}"
                dest, n = root / value, n + 1
    kind = args.media_type
    if kind is None:
        kind = "audio" if suffix in _AUDIO else "video" if suffix in _VIDEO else None
        if kind is None:
            raise ParameterError(
                f"--media-type: cannot tell audio from video by the extension {suffix!r}; "
                "pass --media-type audio or --media-type video"
            )
    return value, kind, src


def _add(args: argparse.Namespace) -> int:
    from dmpano.io import atomic_path

    from .bundle import Bundle
    from .hotspots import hotspots_problem, read_hotspots_document, save_hotspots

    bundle = Bundle.open(args.bundle)
    target_ids = None
    if args.tour is not None:
        from .tour import read_tour

        _, tour = read_tour(args.tour)
        target_ids = {p["id"] for p in tour["panoramas"]}
    doc = read_hotspots_document(bundle, target_ids=target_ids)
    taken = {h["id"] for h in doc["hotspots"]}
    kind = "link" if args.url else "media" if args.media else "travel"
    if args.id is not None:
        hid = check_id(args.id)
        if hid in taken:
            raise ParameterError(
                f"--id: {hid!r} is taken in {bundle.path}; choose another id or remove it "
                f"first with `dmpano hotspot remove {bundle.path} {hid}`"
            )
    else:
        hid = unique_id(slug(args.title, kind) if args.title else kind, taken)
    h: dict = {
        "id": hid,
        "kind": kind,
        "panorama_xy": _position(args, bundle.manifest["panorama"]),
        "title": args.title if args.title is not None else hid,
        "description": args.description,
    }
    src = None
    if kind == "link":
        if not is_http_url(args.url):
            raise ParameterError(f"--url: expected an http:// or https:// URL, got {args.url!r}")
        h["url"] = args.url
    elif kind == "media":
        h["media"], h["media_type"], src = _media_entry(args, bundle.path)
    else:
        h["target"] = check_id(args.target, "--target")
        if target_ids is not None and h["target"] not in target_ids:
            known = ", ".join(sorted(target_ids)) or "none"
            raise ParameterError(
                f"--target: {h['target']!r} is not a panorama of the tour {args.tour} "
                f"(its panoramas: {known})"
            )
        if args.target_yaw is not None:
            from .yaw import wrap_deg

            h["target_yaw_deg"] = wrap_deg(args.target_yaw)
    if args.target_yaw is not None and kind != "travel":
        raise ParameterError("--target-yaw: only with --target (a travel hot spot)")
    new = [*doc["hotspots"], h]
    # everything but the media file's existence is checked before the copy
    trial = {**doc, "hotspots": new}
    problem = hotspots_problem(
        trial, panorama=bundle.manifest["panorama"], root=None, target_ids=target_ids
    )
    if problem is not None:
        hint = "; check --at, or --yaw and --pitch" if ".panorama_xy:" in problem else ""
        raise ParameterError(f"the new hot spot is invalid: {problem}{hint}")
    copied = None
    if src is not None:
        dest = bundle.path / h["media"]
        if not dest.exists():
            dest.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(dest) as tmp:
                shutil.copyfile(src, tmp)
            copied = dest
    try:
        file = save_hotspots(bundle, new, target_ids=target_ids)
    except BaseException:
        if copied is not None:
            copied.unlink(missing_ok=True)
        raise
    if not args.quiet:
        x, y = h["panorama_xy"]
        print(f"added {kind} hot spot {hid!r} at ({x:.1f}, {y:.1f}) to {file}", file=sys.stderr)
    return 0


def _list(args: argparse.Namespace) -> int:
    from rich.table import Table

    from .bundle import Bundle
    from .hotspots import load_hotspots
    from .yaw import x_to_yaw, y_to_pitch

    bundle = Bundle.open(args.bundle)
    hotspots = load_hotspots(bundle)
    pano = bundle.manifest["panorama"]
    table = Table(title=f"hot spots of {bundle.path}")
    for col in ("id", "kind", "x, y", "yaw°", "pitch°", "title", "url / media / target"):
        table.add_column(col, overflow="fold")
    for h in hotspots:
        x, y = h["panorama_xy"]
        what = h.get("url") or h.get("media") or h.get("target", "")
        if h["kind"] == "media":
            what = f"{what} ({h['media_type']})"
        if h.get("target_yaw_deg") is not None:
            what = f"{what} @ {h['target_yaw_deg']:.1f}°"
        table.add_row(
            h["id"],
            h["kind"],
            f"{x:.1f}, {y:.1f}",
            f"{x_to_yaw(pano, x):.1f}",
            f"{y_to_pitch(pano, y):.1f}",
            h["title"],
            what,
        )
    console = table_console()
    if hotspots:
        console.print(table)
    else:
        console.print(f"no hot spots in {bundle.path}")
    return 0


def _remove(args: argparse.Namespace) -> int:
    from .bundle import Bundle
    from .hotspots import load_hotspots, save_hotspots

    bundle = Bundle.open(args.bundle)
    hotspots = load_hotspots(bundle)
    keep = [h for h in hotspots if h["id"] != args.id]
    if len(keep) == len(hotspots):
        known = ", ".join(h["id"] for h in hotspots) or "none"
        raise ParameterError(
            f"ID: no hot spot {args.id!r} in {bundle.path} (its hot spots: {known}); "
            f"see `dmpano hotspot list {bundle.path}`"
        )
    file = save_hotspots(bundle, keep)
    if not args.quiet:
        print(f"removed hot spot {args.id!r} from {file}", file=sys.stderr)
    return 0
