"""A tour: several bundles, a map of where they were taken, travel links between them.

§6 of the paper browses "a layout of the locations that have panoramic images" and
travels between panoramas through travel links. A tour is a folder ``TOUR_DIR`` with a
``tour.json`` (schema ``tour.schema.json`` in this package, ``docs/tour.schema.json`` an
identical copy; described in ``docs/tours.md``), optionally a map image, and bundles
referred to by path (relative to ``TOUR_DIR`` or absolute).

:func:`tour_problem` checks what the schema cannot: unique panorama ids, ``start`` and
every link's ``from`` / ``to`` naming a panorama, no link to itself and at most one link
per ``(from, to)``, the map image a relative path inside ``TOUR_DIR`` that exists, and
``map_xy`` inside the map. :func:`load_tour` also opens every bundle
(:meth:`dmpano.bundle.Bundle.open`) and its hot spots (travel targets checked against
the tour's panorama ids).
"""

from __future__ import annotations

import copy
import os
from collections.abc import Mapping
from pathlib import Path

from dmpano.errors import BundleError, DmpanoError, check_param

from .jsonfile import (
    document_problem,
    inside,
    read_json,
    relative_path_problem,
    write_json,
)
from .manifest import _short

#: file name of the tour inside its folder
TOUR_NAME = "tour.json"
FORMAT = "dmpano-tour"
VERSION = 1
SCHEMA_NAME = "tour.schema.json"

_FIX = "fix it with the `dmpano tour` commands or edit the file"


def empty_tour(title: str = "") -> dict:
    """A tour document without panoramas, map or links."""
    return {
        "format": FORMAT,
        "version": VERSION,
        "title": title,
        "start": None,
        "map": None,
        "panoramas": [],
        "links": [],
    }


def tour_file(path: str | os.PathLike) -> Path:
    """``TOUR_DIR/tour.json`` for a tour folder (a path to ``tour.json`` is kept)."""
    check_param(isinstance(path, str | os.PathLike), "path", "a str or os.PathLike", path)
    p = Path(path)
    if p.name == TOUR_NAME and not p.is_dir():
        return p
    return p / TOUR_NAME


def bundle_path(root: Path, bundle: str) -> Path:
    """The bundle folder a panorama's ``bundle`` names (relative to ``root`` or absolute)."""
    p = Path(bundle)
    return p if p.is_absolute() else root / p


def tour_problem(doc: object, *, root: Path | None = None) -> str | None:
    """The first problem of a tour document as ``"<json path>: <problem>"``, or None.

    Parameters
    ----------
    doc : object
        The parsed ``tour.json``.
    root : Path, optional
        ``TOUR_DIR``: the map image must exist in it. None skips the existence check.
    """
    problem = document_problem(doc, FORMAT, VERSION, SCHEMA_NAME)
    if problem is not None:
        return problem
    ids: dict[str, int] = {}
    for i, p in enumerate(doc["panoramas"]):
        if p["id"] in ids:
            return (
                f"$.panoramas[{i}].id: duplicate id {p['id']!r} (also $.panoramas[{ids[p['id']]}])"
            )
        ids[p["id"]] = i
        if "\\" in p["bundle"]:
            return f"$.panoramas[{i}].bundle: {_short(p['bundle'])} has backslashes (use /)"
    known = ", ".join(ids) or "none"
    if doc["start"] is None:
        if ids:
            return "$.start: null but the tour has panoramas; set it to one of: " + known
    elif doc["start"] not in ids:
        return f"$.start: {doc['start']!r} is not a panorama of the tour (its panoramas: {known})"
    pairs: dict[tuple[str, str], int] = {}
    for i, link in enumerate(doc["links"]):
        for end in ("from", "to"):
            if link[end] not in ids:
                return (
                    f"$.links[{i}].{end}: {link[end]!r} is not a panorama of the tour "
                    f"(its panoramas: {known})"
                )
        if link["from"] == link["to"]:
            return f"$.links[{i}]: a link from {link['from']!r} to itself"
        key = (link["from"], link["to"])
        if key in pairs:
            return (
                f"$.links[{i}]: a second link from {key[0]!r} to {key[1]!r} "
                f"(also $.links[{pairs[key]}])"
            )
        pairs[key] = i
    m = doc["map"]
    if m is not None:
        bad = relative_path_problem(m["image"])
        if bad is not None:
            return f"$.map.image: {_short(m['image'])} has {bad}"
        if root is not None and not (inside(root, m["image"]) and (root / m["image"]).is_file()):
            return f"$.map.image: {m['image']} does not exist in {root}"
        for i, p in enumerate(doc["panoramas"]):
            xy = p["map_xy"]
            if xy is not None and not (
                -0.5 <= xy[0] <= m["width"] - 0.5 and -0.5 <= xy[1] <= m["height"] - 0.5
            ):
                return (
                    f"$.panoramas[{i}].map_xy: {_short(xy)} is outside the "
                    f"{m['width']}x{m['height']} map"
                )
    return None


def read_tour(path: str | os.PathLike) -> tuple[Path, dict]:
    """Read and validate ``tour.json`` without opening the bundles.

    Returns
    -------
    (pathlib.Path, dict)
        The file and its document.

    Raises
    ------
    BundleError
        One line: missing file, invalid JSON, or the first problem by its JSON path.
    """
    file = tour_file(path)
    if not file.is_file():
        raise BundleError(
            f"{file} does not exist; create the tour with `dmpano tour create {file.parent}`"
        )
    doc = read_json(file, _FIX)
    problem = tour_problem(doc, root=file.parent)
    if problem is not None:
        raise BundleError(f"{file}: {problem}; {_FIX}")
    return file, doc


def load_tour(path: str | os.PathLike) -> dict:
    """Read a tour, validate it, open every bundle and check every bundle's hot spots.

    Parameters
    ----------
    path : str or os.PathLike
        ``TOUR_DIR`` or its ``tour.json``.

    Returns
    -------
    dict
        The document as in the file, plus keys starting with ``_`` that are not part of
        the format (drop them with :func:`tour_document` before writing it out):
        ``_dir`` (``TOUR_DIR``, a Path), and in every ``panoramas[i]``: ``_bundle_path``
        (the absolute bundle folder), ``_bundle`` (the opened
        :class:`~dmpano.bundle.Bundle`) and ``_hotspots`` (its authored hot spots, travel
        targets checked against the tour's ids).

    Raises
    ------
    BundleError
        One line naming the tour file, the JSON path, the problem and the fix; a bundle
        that does not open is reported with the panorama's path
        (``$.panoramas[1].bundle: ...``).
    """
    from .bundle import Bundle
    from .hotspots import load_hotspots

    file, doc = read_tour(path)
    root = file.parent
    out = copy.deepcopy(doc)
    out["_dir"] = root.resolve()
    ids = {p["id"] for p in doc["panoramas"]}
    for i, p in enumerate(out["panoramas"]):
        folder = bundle_path(root, p["bundle"])
        try:
            bundle = Bundle.open(folder)
            hotspots = load_hotspots(bundle, target_ids=ids)
        except DmpanoError as exc:
            raise BundleError(
                f"{file}: $.panoramas[{i}].bundle ({p['id']}): {exc}; or remove it with "
                f"`dmpano tour remove {root} {p['id']}`"
            ) from exc
        p["_bundle_path"] = folder.resolve()
        p["_bundle"] = bundle
        p["_hotspots"] = hotspots
    return out


def tour_document(tour: Mapping) -> dict:
    """The JSON document of a tour: :func:`load_tour`'s result without its ``_`` keys."""

    def strip(obj):
        if isinstance(obj, Mapping):
            return {k: strip(v) for k, v in obj.items() if not str(k).startswith("_")}
        if isinstance(obj, list):
            return [strip(v) for v in obj]
        return obj

    return strip(tour)


def save_tour(path: str | os.PathLike, doc: Mapping) -> Path:
    """Validate a tour document and write ``tour.json`` atomically.

    Nothing is written when the document is invalid (the file stays as it was). The
    bundles are not opened here; :func:`load_tour` does that.

    Raises
    ------
    BundleError
        The document is invalid (one line naming the JSON path).
    OutputError
        The file cannot be written.
    """
    file = tour_file(path)
    doc = tour_document(doc)
    problem = tour_problem(doc, root=file.parent)
    if problem is not None:
        raise BundleError(f"{file}: {problem}; nothing was written")
    return write_json(file, doc)
