"""The inputs of a batch: every video and still folder among the paths a user gives.

An input is a file, a folder, a quoted glob, or ``@LIST`` (a text file with one input
per line, ``#`` comments and blank lines skipped, relative paths taken from the list's
folder). A file given by name is a video whatever its extension; a glob matches videos
by extension; an image file (given or matched) stands for its folder: the still turn it
belongs to. A folder with at least two
images directly inside is a still turn; any other folder is searched, below it, for
videos (by extension) and still folders. Bundles, exported sites, hidden folders and the
batch's own output are never inputs.

Each input gets the name of its bundle, ``OUTDIR/<name>/``: the file's stem or the
folder's name as an id (lower case, ``a-z0-9_-``). Names that collide all get the first
six hex digits of the SHA-1 of their resolved path, so that a name does not depend on
the order of the inputs or on which others are in the batch with it.
"""

from __future__ import annotations

import glob
import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

from dmpano.bundle.jsonfile import slug
from dmpano.errors import InputError
from dmpano.io.image import is_image_file

#: extensions of the files a folder search takes as videos (lower case)
VIDEO_EXTENSIONS: tuple[str, ...] = (
    ".mp4",
    ".mov",
    ".m4v",
    ".avi",
    ".mkv",
    ".webm",
    ".mpg",
    ".mpeg",
    ".wmv",
    ".flv",
    ".3gp",
    ".ts",
    ".mts",
    ".m2ts",
)


@dataclass(frozen=True)
class BatchInput:
    """One input of a batch.

    Attributes
    ----------
    path : Path
        The video file or still folder, resolved.
    name : str
        Its bundle's folder name under the batch's output.
    kind : str
        ``"video"``, ``"stills"`` or ``"missing"`` (given, but not there: recorded as a
        failure, the batch goes on).
    """

    path: Path
    name: str
    kind: str


def _is_glob(text: str) -> bool:
    return any(c in text for c in "*?[")


def _skip_folder(folder: Path) -> bool:
    """Folders a search does not enter: hidden ones, bundles and exported sites."""
    return (
        folder.name.startswith(".")
        or (folder / "manifest.json").is_file()
        or (folder / "site.json").is_file()
    )


def _image_count(folder: Path, at_least: int = 2) -> int:
    n = 0
    try:
        with os.scandir(folder) as it:
            for e in it:
                if e.is_file() and is_image_file(e.name):
                    n += 1
                    if n >= at_least:
                        break
    except OSError:
        return 0
    return n


def _search(folder: Path, found: list[tuple[Path, str]], outside: Path | None) -> None:
    """Videos and still folders in and below ``folder`` (sorted, depth first)."""
    if _image_count(folder) >= 2:
        found.append((folder, "stills"))
        return
    try:
        entries = sorted(os.scandir(folder), key=lambda e: e.name)
    except OSError:
        return
    for e in entries:
        p = Path(e.path)
        if e.is_dir():
            if not _skip_folder(p) and not _within(p, outside):
                _search(p, found, outside)
        elif e.is_file() and p.suffix.lower() in VIDEO_EXTENSIONS:
            found.append((p, "video"))


def _within(path: Path, folder: Path | None) -> bool:
    if folder is None:
        return False
    try:
        path.resolve().relative_to(folder)
    except ValueError:
        return False
    return True


def _expand(spec: str, base: Path, outside: Path | None, depth: int = 0):
    """(path, kind) of the inputs one spec names."""
    if spec.startswith("@"):
        if depth > 4:
            raise InputError(f"{spec}: lists of lists nest deeper than 4; flatten them")
        listing = (base / spec[1:]).expanduser()
        try:
            lines = listing.read_text(encoding="utf-8").splitlines()
        except (OSError, UnicodeDecodeError) as exc:
            raise InputError(
                f"cannot read the input list {listing}: {getattr(exc, 'strerror', None) or exc}"
            ) from None
        for line in lines:
            line = line.strip()
            if line and not line.startswith("#"):
                yield from _expand(line, listing.parent, outside, depth + 1)
        return
    path = Path(spec).expanduser()
    path = path if path.is_absolute() else base / path
    if not path.exists() and _is_glob(spec):
        for match in sorted(glob.glob(str(path), recursive=True)):
            m = Path(match)
            if m.is_dir():
                if not _skip_folder(m):
                    yield from _one(m, outside)
            elif is_image_file(m.name):
                yield m.parent, "stills"
            elif m.suffix.lower() in VIDEO_EXTENSIONS:
                yield m, "video"  # other files a glob matches (notes, sidecars) are not
        return
    yield from _one(path, outside)


def _one(path: Path, outside: Path | None):
    if path.is_dir():
        found: list[tuple[Path, str]] = []
        _search(path, found, outside)
        yield from found
    elif path.is_file():
        yield (path.parent, "stills") if is_image_file(path.name) else (path, "video")
    else:
        yield path, "missing"


def name_inputs(items: list[tuple[Path, str]]) -> list[BatchInput]:
    """Names for resolved, distinct inputs: the slug of the stem (a file) or of the name
    (a folder); names that collide are prefixed with their parent folder's name, and
    those that still collide get ``-`` and 6 hex digits of their path's SHA-1. The same
    inputs always get the same names, whatever their order."""

    def collide(names: list[str]) -> set[str]:
        seen: dict[str, int] = {}
        for n in names:
            seen[n] = seen.get(n, 0) + 1
        return {n for n, k in seen.items() if k > 1}

    names = [slug(p.name if kind == "stills" else p.stem, "input") for p, kind in items]
    twice = collide(names)
    names = [
        slug(f"{p.parent.name}-{n}", n)[:57] if n in twice else n
        for (p, _), n in zip(items, names, strict=True)
    ]
    twice = collide(names)
    out = []
    for (p, kind), n in zip(items, names, strict=True):
        if n in twice:
            n = f"{n[:57]}-{hashlib.sha1(os.fsencode(str(p))).hexdigest()[:6]}"
        out.append(BatchInput(p, n, kind))
    return out


def find_inputs(specs: list[str], out_dir: Path | None = None) -> list[BatchInput]:
    """Every video and still folder the specs name (see the module docstring), in the
    order given, each once, none inside ``out_dir``.

    Parameters
    ----------
    specs : list of str
        Files, folders, globs and ``@LIST`` files.
    out_dir : Path, optional
        The batch's output folder: nothing in it is an input (its bundles hold images).

    Raises
    ------
    InputError
        No spec names anything, or an ``@LIST`` cannot be read.
    """
    outside = None if out_dir is None else Path(out_dir).resolve()
    seen: set[Path] = set()
    items: list[tuple[Path, str]] = []
    for spec in specs:
        for path, kind in _expand(str(spec), Path.cwd(), outside):
            resolved = path.resolve() if kind != "missing" else path.absolute()
            if resolved in seen or (kind != "missing" and _within(resolved, outside)):
                continue
            seen.add(resolved)
            items.append((resolved, kind))
    if not items:
        raise InputError(
            f"no video or still folder among the inputs ({' '.join(map(str, specs))}); "
            f"pass video files ({' '.join(e[1:] for e in VIDEO_EXTENSIONS[:6])} ...), "
            "folders of images or folders holding them"
        )
    return name_inputs(items)
