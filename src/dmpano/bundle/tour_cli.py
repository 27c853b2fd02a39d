"""``dmpano tour create | add | link | map | remove | list | autolink TOUR_DIR ...``.

A thin front over :mod:`dmpano.bundle.tour` and :mod:`dmpano.bundle.autolink`. Every
change reads ``tour.json`` (which must be valid), applies the change, validates the whole
document and writes it atomically: a refused change leaves the file as it was. The
``autolink`` options are generated from :class:`dmpano.bundle.autolink.AutolinkConfig`.
See ``docs/tours.md``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path

from dmpano.cli import command_help
from dmpano.errors import InputError, OutputError, ParameterError

from .hotspot_cli import check_id, parse_xy, table_console
from .jsonfile import relative_path_problem, slug

#: namespace prefix of the generated autolink options
AUTOLINK_PREFIX = "autolink_"


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``dmpano tour`` (create, add, link, map, remove, list, autolink)."""
    from dmpano.cli import add_config_options

    from .autolink import AutolinkConfig

    parser = subparsers.add_parser(
        "tour",
        help=command_help("tour"),
        description=(
            "A tour (TOUR_DIR/tour.json, §6 of the paper): panoramas (bundle folders), their "
            "places on a map image, and the travel links between them, set by hand or "
            "proposed by matching the panoramas (autolink)."
        ),
    )
    actions = parser.add_subparsers(dest="tour_action", metavar="ACTION", required=True)

    def quiet(p: argparse.ArgumentParser) -> None:
        p.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")

    p = actions.add_parser("create", help="create an empty tour", description="Create a tour.")
    p.add_argument("tour", metavar="TOUR_DIR", help="the tour folder (created if missing)")
    p.add_argument("--title", metavar="TEXT", default="", help="the tour's title")
    p.add_argument("--force", action="store_true", help="replace an existing tour.json")
    quiet(p)

    p = actions.add_parser(
        "add", help="add a bundle as a panorama", description="Add a bundle to the tour."
    )
    p.add_argument("tour", metavar="TOUR_DIR")
    p.add_argument("bundle", metavar="BUNDLE", help="the bundle folder")
    p.add_argument("--id", metavar="ID", help="panorama id (default: from the folder name)")
    p.add_argument("--title", metavar="TEXT", help="title (default: the folder name)")
    p.add_argument("--map-xy", metavar="X,Y", help="its place on the map image, in map pixels")
    p.add_argument("--start", action="store_true", help="make it the tour's first panorama")
    quiet(p)

    p = actions.add_parser(
        "link",
        help="add or replace the travel link FROM -> TO",
        description=(
            "Add (or replace) the travel link FROM -> TO. Without --yaw the direction is "
            "measured by matching the two panoramas (as autolink does)."
        ),
    )
    p.add_argument("tour", metavar="TOUR_DIR")
    p.add_argument("source", metavar="FROM", help="panorama id the link leaves from")
    p.add_argument("dest", metavar="TO", help="panorama id it leads to")
    p.add_argument("--yaw", metavar="DEG", type=float, help="direction of TO as seen in FROM")
    p.add_argument("--target-yaw", metavar="DEG", type=float, help="initial yaw on arrival")
    quiet(p)

    p = actions.add_parser(
        "map", help="set the map image", description="Copy IMAGE into TOUR_DIR as the map."
    )
    p.add_argument("tour", metavar="TOUR_DIR")
    p.add_argument("image", metavar="IMAGE", help="a plan of the places (png, jpg ...)")
    quiet(p)

    p = actions.add_parser(
        "remove",
        help="remove a panorama and its links",
        description="Remove the panorama ID and every link from or to it.",
    )
    p.add_argument("tour", metavar="TOUR_DIR")
    p.add_argument("id", metavar="ID")
    quiet(p)

    p = actions.add_parser("list", help="list panoramas and links", description="List the tour.")
    p.add_argument("tour", metavar="TOUR_DIR")

    p = actions.add_parser(
        "autolink",
        help="propose travel links by matching the panoramas",
        description=(
            "Match every pair of panoramas (their panorama and zoom-level images, §6) and "
            "store a link both ways, auto: true with its score, for every pair that sees a "
            "common region. Links set by hand are kept; earlier automatic links are replaced."
        ),
    )
    p.add_argument("tour", metavar="TOUR_DIR")
    p.add_argument("--dry-run", action="store_true", help="print the proposals, change nothing")
    quiet(p)
    add_config_options(p, AutolinkConfig, prefix=AUTOLINK_PREFIX)
    return parser


def run(args: argparse.Namespace) -> int:
    """Run ``dmpano tour ACTION``; returns the exit code."""
    return {
        "create": _create,
        "add": _add,
        "link": _link,
        "map": _map,
        "remove": _remove,
        "list": _list,
        "autolink": _autolink,
    }[args.tour_action](args)


def _say(args: argparse.Namespace, text: str) -> None:
    if not getattr(args, "quiet", False):
        print(text, file=sys.stderr)


def _create(args: argparse.Namespace) -> int:
    from dmpano.io.atomic import make_folder

    from .tour import empty_tour, save_tour, tour_file

    file = tour_file(args.tour)
    if file.exists() and not args.force:
        raise OutputError(f"{file} exists; pass --force to replace it")
    make_folder(file.parent, "TOUR_DIR")
    save_tour(file, empty_tour(args.title))
    _say(args, f"created {file}")
    return 0


def _stored_path(root: Path, folder: Path) -> str:
    """The bundle path as stored: relative to TOUR_DIR when possible, POSIX separators."""
    try:
        rel = Path(os.path.relpath(folder.resolve(), root.resolve())).as_posix()
    except ValueError:  # another drive (Windows)
        return folder.resolve().as_posix()
    return rel


def _add(args: argparse.Namespace) -> int:
    from .bundle import Bundle
    from .tour import read_tour, save_tour

    file, doc = read_tour(args.tour)
    bundle = Bundle.open(args.bundle)
    name = bundle.path.resolve().name
    taken = {p["id"] for p in doc["panoramas"]}
    pid = check_id(args.id) if args.id is not None else slug(name, "panorama")
    if pid in taken:
        raise ParameterError(
            f"--id: {pid!r} is already a panorama of {file}; pass another --id, or remove "
            f"it first with `dmpano tour remove {file.parent} {pid}`"
        )
    xy = parse_xy(args.map_xy, "--map-xy") if args.map_xy is not None else None
    if xy is not None and doc["map"] is None:
        raise ParameterError(
            f"--map-xy: the tour has no map yet; set one with `dmpano tour map {file.parent} "
            "IMAGE` first"
        )
    doc["panoramas"].append(
        {
            "id": pid,
            "bundle": _stored_path(file.parent, bundle.path),
            "title": args.title if args.title is not None else name,
            "map_xy": xy,
        }
    )
    if doc["start"] is None or args.start:
        doc["start"] = pid
    save_tour(file, doc)
    _say(args, f"added panorama {pid!r} ({bundle.path}) to {file}")
    return 0


def _open_panorama(file: Path, doc: dict, pid: str, what: str):
    from .bundle import Bundle
    from .tour import bundle_path

    for p in doc["panoramas"]:
        if p["id"] == pid:
            return Bundle.open(bundle_path(file.parent, p["bundle"]))
    known = ", ".join(p["id"] for p in doc["panoramas"]) or "none"
    raise ParameterError(f"{what}: {pid!r} is not a panorama of {file} (its panoramas: {known})")


def _link(args: argparse.Namespace) -> int:
    from .autolink import match_bundles
    from .tour import read_tour, save_tour
    from .yaw import wrap_deg

    file, doc = read_tour(args.tour)
    a = _open_panorama(file, doc, args.source, "FROM")
    b = _open_panorama(file, doc, args.dest, "TO")
    if args.source == args.dest:
        raise ParameterError(f"TO: a link from {args.source!r} to itself; name another panorama")
    link = {"from": args.source, "to": args.dest, "auto": False, "score": None}
    if args.yaw is None:
        proposal = match_bundles(a, b)
        if not proposal.accepted:
            raise ParameterError(
                f"--yaw: not given, and matching {args.source!r} against {args.dest!r} "
                f"found no common region ({proposal.reason}); pass --yaw DEG"
            )
        link.update(auto=True, score=round(proposal.score, 4))
        yaw = proposal.yaw_deg
        target = proposal.target_yaw_deg if args.target_yaw is None else args.target_yaw
    else:
        yaw, target = args.yaw, args.target_yaw
    link["yaw_deg"] = round(wrap_deg(yaw), 3)
    link["target_yaw_deg"] = None if target is None else round(wrap_deg(target), 3)
    link = {k: link[k] for k in ("from", "to", "yaw_deg", "target_yaw_deg", "auto", "score")}
    links = [x for x in doc["links"] if (x["from"], x["to"]) != (args.source, args.dest)]
    replaced = len(links) != len(doc["links"])
    doc["links"] = [*links, link]
    save_tour(file, doc)
    how = f"matched, score {link['score']}" if link["auto"] else "given"
    verb = "replaced" if replaced else "added"
    _say(
        args,
        f"{verb} link {args.source!r} -> {args.dest!r} at yaw {link['yaw_deg']}° ({how}) in {file}",
    )
    return 0


def _map(args: argparse.Namespace) -> int:
    from dmpano.io import atomic_path
    from dmpano.io.image import imread

    from .tour import read_tour, save_tour, tour_problem

    file, doc = read_tour(args.tour)
    src = Path(args.image)
    if not src.is_file():
        raise InputError(f"IMAGE: {src} does not exist or is not a file; check the path")
    img = imread(src)
    root = file.parent
    try:
        rel = src.resolve().relative_to(root.resolve()).as_posix()
    except ValueError:
        rel = None
    copy = rel is None or relative_path_problem(rel) is not None
    if copy:
        rel = "map" + src.suffix.lower()
    doc["map"] = {"image": rel, "width": int(img.shape[1]), "height": int(img.shape[0])}
    # refuse (e.g. a panorama's map_xy outside the new map) before replacing any file
    problem = tour_problem(doc, root=None)
    if problem is not None:
        raise ParameterError(f"IMAGE: the tour would be invalid with this map: {problem}")
    if copy:
        with atomic_path(root / rel) as tmp:
            shutil.copyfile(src, tmp)
    save_tour(file, doc)
    _say(args, f"map {rel} ({img.shape[1]}x{img.shape[0]}) set in {file}")
    return 0


def _remove(args: argparse.Namespace) -> int:
    from dmpano.errors import DmpanoError

    from .hotspots import load_hotspots
    from .tour import bundle_path, read_tour, save_tour

    file, doc = read_tour(args.tour)
    ids = [p["id"] for p in doc["panoramas"]]
    if args.id not in ids:
        known = ", ".join(ids) or "none"
        raise ParameterError(
            f"ID: {args.id!r} is not a panorama of {file} (its panoramas: {known})"
        )
    # a travel hot spot still leading to it would make the tour invalid
    for p in doc["panoramas"]:
        if p["id"] == args.id:
            continue
        try:
            hotspots = load_hotspots(bundle_path(file.parent, p["bundle"]))
        except DmpanoError:
            continue  # a broken bundle is reported by load_tour, not here
        for h in hotspots:
            if h["kind"] == "travel" and h["target"] == args.id:
                raise ParameterError(
                    f"ID: the hot spot {h['id']!r} of {p['id']!r} travels to {args.id!r}; "
                    "remove it first with `dmpano hotspot remove "
                    f"{bundle_path(file.parent, p['bundle']).resolve()} {h['id']}`"
                )
    doc["panoramas"] = [p for p in doc["panoramas"] if p["id"] != args.id]
    before = len(doc["links"])
    doc["links"] = [x for x in doc["links"] if args.id not in (x["from"], x["to"])]
    if doc["start"] == args.id:
        doc["start"] = doc["panoramas"][0]["id"] if doc["panoramas"] else None
    save_tour(file, doc)
    _say(args, f"removed {args.id!r} and {before - len(doc['links'])} links from {file}")
    return 0


def _list(args: argparse.Namespace) -> int:
    from rich.table import Table

    from .tour import load_tour

    tour = load_tour(args.tour)
    console = table_console()
    m = tour["map"]
    head = f"tour {tour['title']!r}: start {tour['start']}, map " + (
        f"{m['image']} ({m['width']}x{m['height']})" if m else "none"
    )
    console.print(head)
    table = Table(title="panoramas")
    for col in ("id", "title", "bundle", "panorama", "map x, y", "hot spots"):
        table.add_column(col, overflow="fold")
    for p in tour["panoramas"]:
        pano = p["_bundle"].manifest["panorama"]
        kind = "360°" if pano["wraps"] else f"{pano['span_deg']:.0f}°"
        xy = p["map_xy"]
        table.add_row(
            p["id"],
            p["title"],
            p["bundle"],
            f"{pano['width']}x{pano['height']} {kind}",
            "" if xy is None else f"{xy[0]:.0f}, {xy[1]:.0f}",
            str(len(p["_hotspots"])),
        )
    console.print(table)
    links = Table(title="links")
    for col in ("from", "to", "yaw°", "target yaw°", "auto", "score"):
        links.add_column(col)
    for x in tour["links"]:
        t = x["target_yaw_deg"]
        links.add_row(
            x["from"],
            x["to"],
            f"{x['yaw_deg']:.1f}",
            "" if t is None else f"{t:.1f}",
            "yes" if x["auto"] else "no",
            "" if x["score"] is None else f"{x['score']:.2f}",
        )
    console.print(links)
    return 0


def _autolink(args: argparse.Namespace) -> int:
    from rich.table import Table

    from dmpano.cli import config_from_args

    from .autolink import AutolinkConfig, propose_links
    from .tour import load_tour, save_tour, tour_file
    from .yaw import wrap_deg

    config = config_from_args(AutolinkConfig, args, prefix=AUTOLINK_PREFIX)
    tour = load_tour(args.tour)
    bundles = {p["id"]: p["_bundle"] for p in tour["panoramas"]}
    proposals = propose_links(bundles, config)
    manual = {(x["from"], x["to"]) for x in tour["links"] if not x["auto"]}
    links = [x for x in tour["links"] if not x["auto"]]
    table = Table(title="automatic travel links")
    for col in ("from", "to", "yaw°", "target yaw°", "score", "matches", "result"):
        table.add_column(col, overflow="fold")
    added = 0
    for (a, b), p in proposals.items():
        if p.accepted and (a, b) not in manual:
            links.append(
                {
                    "from": a,
                    "to": b,
                    "yaw_deg": round(wrap_deg(p.yaw_deg), 3),
                    "target_yaw_deg": round(wrap_deg(p.target_yaw_deg), 3),
                    "auto": True,
                    "score": round(p.score, 4),
                }
            )
            added += 1
        result = "link" if p.accepted else "no link"
        if p.accepted and (a, b) in manual:
            result = "kept the link set by hand"
        table.add_row(
            a,
            b,
            f"{p.yaw_deg:.1f}" if p.accepted else "",
            f"{p.target_yaw_deg:.1f}" if p.accepted else "",
            f"{p.score:.2f}",
            f"{p.inliers}/{p.matches}",
            f"{result}: {p.reason}",
        )
    if not args.quiet:
        table_console(stderr=True).print(table)
    if args.dry_run:
        return 0
    tour["links"] = links
    file = save_tour(tour_file(args.tour), tour)
    _say(args, f"{added} automatic links written to {file}")
    return 0
