"""Authored hot spots of a bundle: ``BUNDLE/hotspots.json`` (§6 of the paper).

The paper's rendering system defines "several kinds of hot spots on the panoramic
images: a Hyperlink to a Web Site, a media to a audio/video clip, and a Travel link to
other panorama" (§6). Here they are kinds ``link``, ``media`` and ``travel``, each placed
at a panorama pixel of the bundle. The file is optional (absent = no hot spot); its
schema is ``hotspots.schema.json`` (this package; ``docs/hotspots.schema.json`` is an
identical copy), documented in ``docs/tours.md``.

Beyond the schema, :func:`hotspots_problem` checks: unique ids; ``url`` an http(s) URL;
``media`` a relative path inside the bundle (no ``..``) to an existing file, or an http(s)
URL; ``panorama_xy`` inside the panorama; a travel ``target`` one of the tour's panorama
ids when those are given. Every error is one :class:`~dmpano.errors.BundleError` line
naming the file, the JSON path, the problem and the fix.
"""

from __future__ import annotations

import os
from collections.abc import Collection, Mapping, Sequence
from pathlib import Path

from dmpano.errors import BundleError, check_param

from .jsonfile import (
    document_problem,
    inside,
    is_http_url,
    read_json,
    relative_path_problem,
    write_json,
)
from .manifest import _short

#: file name of the hot-spot file inside a bundle folder
HOTSPOTS_NAME = "hotspots.json"
#: the file's ``format`` and ``version``
FORMAT = "dmpano-hotspots"
VERSION = 1
SCHEMA_NAME = "hotspots.schema.json"
#: the kinds of hot spot (§6: hyperlink, audio/video media, travel link)
KINDS = ("link", "media", "travel")
#: folder of a bundle that ``dmpano hotspot add --media`` copies files into
MEDIA_DIR = "media"

_FIX = "fix that entry or remove it with `dmpano hotspot remove BUNDLE ID` (or edit the file)"


def empty_document() -> dict:
    """A hot-spot document with no hot spot."""
    return {"format": FORMAT, "version": VERSION, "hotspots": []}


def _xy_problem(xy: Sequence[float], width: int, height: int) -> str | None:
    x, y = float(xy[0]), float(xy[1])
    if not (-0.5 <= x <= width - 0.5 and -0.5 <= y <= height - 0.5):
        return (
            f"{_short([x, y])} is outside the panorama (x in [-0.5, {width - 0.5}], "
            f"y in [-0.5, {height - 0.5}])"
        )
    return None


def hotspots_problem(
    doc: object,
    *,
    panorama: Mapping,
    root: Path | None = None,
    target_ids: Collection[str] | None = None,
) -> str | None:
    """The first problem of a hot-spot document as ``"<json path>: <problem>"``, or None.

    Parameters
    ----------
    doc : object
        The parsed ``hotspots.json``.
    panorama : mapping
        The bundle's ``manifest["panorama"]`` (its ``width`` and ``height``).
    root : Path, optional
        The bundle folder: relative ``media`` paths must name files inside it. None skips
        the existence check (not the path rules).
    target_ids : collection of str, optional
        The panorama ids of the tour; a travel ``target`` must be one of them. None skips
        that check (a bundle on its own does not know its tour).
    """
    problem = document_problem(doc, FORMAT, VERSION, SCHEMA_NAME)
    if problem is not None:
        return problem
    width, height = int(panorama["width"]), int(panorama["height"])
    seen: dict[str, int] = {}
    for i, h in enumerate(doc["hotspots"]):
        at = f"$.hotspots[{i}]"
        if h["id"] in seen:
            return f"{at}.id: duplicate id {h['id']!r} (also $.hotspots[{seen[h['id']]}])"
        seen[h["id"]] = i
        xy = _xy_problem(h["panorama_xy"], width, height)
        if xy is not None:
            return f"{at}.panorama_xy: {xy}"
        if "url" in h and not is_http_url(h["url"]):
            return f"{at}.url: expected an http:// or https:// URL, got {_short(h['url'])}"
        if "media" in h:
            m = h["media"]
            if "://" in m or ":" in m.split("/")[0]:
                if not is_http_url(m):
                    return (
                        f"{at}.media: expected a file inside the bundle or an http(s) URL, "
                        f"got {_short(m)}"
                    )
            else:
                bad = relative_path_problem(m)
                if bad is not None:
                    return f"{at}.media: {_short(m)} has {bad}"
                if root is not None and not (inside(root, m) and (root / m).is_file()):
                    return f"{at}.media: {m} does not exist in the bundle {root}"
        if h["kind"] == "travel" and target_ids is not None and h["target"] not in target_ids:
            known = ", ".join(sorted(target_ids)) or "none"
            return (
                f"{at}.target: {h['target']!r} is not a panorama of the tour "
                f"(its panoramas: {known})"
            )
    return None


def _resolve(bundle) -> tuple[Path, Mapping]:
    """(bundle folder, manifest panorama section) of a path or an opened Bundle."""
    from .bundle import Bundle

    if not isinstance(bundle, Bundle):
        check_param(
            isinstance(bundle, str | os.PathLike), "bundle", "a bundle folder or Bundle", bundle
        )
        bundle = Bundle.open(bundle)
    return bundle.path, bundle.manifest["panorama"]


def read_hotspots_document(bundle, *, target_ids: Collection[str] | None = None) -> dict:
    """The validated ``hotspots.json`` document of ``bundle`` (an empty one if absent).

    Parameters
    ----------
    bundle : str, os.PathLike or Bundle
        The bundle folder (opened and validated) or an opened bundle.
    target_ids : collection of str, optional
        The tour's panorama ids, to check travel targets against.

    Raises
    ------
    BundleError
        One line: the bundle does not open, or the file is not valid JSON, or the first
        problem found (``hotspots.json: $.hotspots[2].url: ...; fix ...``).
    """
    root, panorama = _resolve(bundle)
    file = root / HOTSPOTS_NAME
    if not file.exists():
        return empty_document()
    doc = read_json(file, _FIX)
    problem = hotspots_problem(doc, panorama=panorama, root=root, target_ids=target_ids)
    if problem is not None:
        raise BundleError(f"{file}: {problem}; {_FIX}")
    return doc


def load_hotspots(bundle, *, target_ids: Collection[str] | None = None) -> list[dict]:
    """The authored hot spots of a bundle, validated (``[]`` when it has no hotspots.json).

    Parameters
    ----------
    bundle : str, os.PathLike or Bundle
        The bundle folder or an opened :class:`~dmpano.bundle.Bundle`.
    target_ids : collection of str, optional
        The panorama ids of the tour the bundle belongs to: travel targets are checked
        against them. None (a bundle on its own) skips that check.

    Returns
    -------
    list of dict
        The ``hotspots`` entries as in the file (see ``docs/tours.md``).

    Raises
    ------
    BundleError
        One line naming the file, the JSON path, the problem and the fix.
    """
    return read_hotspots_document(bundle, target_ids=target_ids)["hotspots"]


def save_hotspots(
    bundle, hotspots: Sequence[Mapping], *, target_ids: Collection[str] | None = None
) -> Path:
    """Validate ``hotspots`` and write them to ``BUNDLE/hotspots.json`` atomically.

    Nothing is written when a hot spot is invalid: the file on disk stays as it was.

    Parameters
    ----------
    bundle : str, os.PathLike or Bundle
    hotspots : sequence of mapping
        The complete new list (it replaces the file's).
    target_ids : collection of str, optional
        As for :func:`load_hotspots`.

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    BundleError
        A hot spot is invalid (the message names it by its JSON path).
    OutputError
        The file cannot be written.
    """
    root, panorama = _resolve(bundle)
    check_param(
        isinstance(hotspots, Sequence) and not isinstance(hotspots, str),
        "hotspots",
        "a list of hot-spot dicts",
        type(hotspots).__name__,
    )
    doc = empty_document()
    doc["hotspots"] = [dict(h) for h in hotspots]
    file = root / HOTSPOTS_NAME
    problem = hotspots_problem(doc, panorama=panorama, root=root, target_ids=target_ids)
    if problem is not None:
        raise BundleError(f"{file}: {problem}; nothing was written")
    return write_json(file, doc)
