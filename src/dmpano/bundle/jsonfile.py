"""What the authored JSON files (``hotspots.json``, ``tour.json``) share.

Reading with one-line errors, schema validation that names the first problem by its JSON
path (the manifest's wording, :mod:`dmpano.bundle.manifest`), the id pattern, URL and
relative-path rules, and the atomic JSON write.
"""

from __future__ import annotations

import functools
import json
import re
import unicodedata
import urllib.parse
from importlib import resources
from pathlib import Path, PurePosixPath

from dmpano.errors import BundleError
from dmpano.io import atomic_write_text

from .manifest import _describe, _json_type, _short, json_path

#: the id pattern of hot spots and tour panoramas
ID_PATTERN = re.compile(r"^[a-z0-9][a-z0-9_-]{0,63}$")


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not valid JSON")


#: a dict, or a list of dicts, whose compact text is longer than this is laid out
#: one member a line (see :func:`dumps_lines`)
LINE_CHARS = 2000


def dumps_lines(doc: object, expand_depth: int = 2, default=None) -> str:
    """``doc`` as JSON text, laid out for reading and for line-wise diffs at the speed of
    the compact encoder.

    ``json.dumps(indent=...)`` runs Python's pure encoder, 4-5x slower than its C one on a
    manifest of many frames and sprites (0.8 s against 0.18 s, and 2.8x the bytes, for a
    3.4 MB manifest of 383 frames and 76 tracks). Here the top ``expand_depth`` levels of
    objects, and below them any dict or list of dicts longer than :data:`LINE_CHARS`,
    have one member a line (indented by one space a level); all else is compact (``","``
    and ``":"``, no spaces), so that each frame and each sprite, its contour included, is
    one line. NaN and infinity are refused (ValueError); the text is UTF-8-ready (not
    ASCII-escaped) and ends without a newline. ``default`` is ``json.dumps``'s: it turns
    what JSON cannot hold into what it can, or raises TypeError.
    """

    def compact(x: object) -> str:
        return json.dumps(
            x, ensure_ascii=False, allow_nan=False, separators=(",", ":"), default=default
        )

    def dicts(x: object) -> bool:  # a non-empty list of dicts
        return isinstance(x, list) and bool(x) and all(isinstance(v, dict) for v in x)

    def nested(x: object) -> bool:  # a dict or list of dicts with such members
        if isinstance(x, dict):
            return any(isinstance(v, dict) or dicts(v) for v in x.values())
        return dicts(x)

    def lay(x: object, depth: int) -> tuple[str, bool]:
        """x's text from its members' (each encoded once), and whether it spans lines."""
        if not (nested(x) or (depth < expand_depth and isinstance(x, dict) and x)):
            return compact(x), False
        if isinstance(x, dict):
            if not all(isinstance(k, str) for k in x):
                raise TypeError("a key that is not a str")
            keys = [compact(k) + ":" for k in x]
            values = x.values()
            brackets = "{}"
        else:
            keys, values, brackets = [""] * len(x), x, "[]"
        texts = [lay(v, depth + 1) for v in values]
        flat = not any(multi for _, multi in texts)
        if depth >= expand_depth and flat and sum(len(t) + 1 for t, _ in texts) <= LINE_CHARS:
            body = ",".join(k + t for k, (t, _) in zip(keys, texts, strict=True))
            return brackets[0] + body + brackets[1], False
        # one space a level: a member's lines move in with it (JSON text has no raw
        # newline inside a string)
        body = ",\n".join(
            " " + k + (t.replace("\n", "\n ") if multi else t)
            for k, (t, multi) in zip(keys, texts, strict=True)
        )
        return f"{brackets[0]}\n{body}\n{brackets[1]}", True

    return lay(doc, 0)[0]


def read_json(file: Path, fix: str) -> object:
    """Parse ``file`` (UTF-8 JSON; NaN and Infinity refused).

    Raises
    ------
    BundleError
        ``"<file> is not valid JSON (<why>); <fix>"`` and the like, one line.
    """
    try:
        text = file.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise BundleError(f"{file} is not UTF-8 text; {fix}") from exc
    except OSError as exc:
        raise BundleError(f"cannot read {file}: {exc.strerror or exc}; {fix}") from exc
    try:
        return json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise BundleError(
            f"{file} is not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno}); {fix}"
        ) from exc
    except ValueError as exc:
        raise BundleError(f"{file} is not valid JSON ({exc}); {fix}") from exc


def write_json(file: Path, doc: object) -> Path:
    """Write ``doc`` to ``file`` atomically, indented, UTF-8, with a final newline."""
    text = json.dumps(doc, indent=2, ensure_ascii=False, allow_nan=False) + "\n"
    return atomic_write_text(file, text)


@functools.cache
def load_schema(name: str) -> dict:
    """A schema shipped in ``dmpano/bundle/`` (parsed once; treat it as read-only)."""
    text = resources.files("dmpano.bundle").joinpath(name).read_text(encoding="utf-8")
    return json.loads(text)


@functools.cache
def _validator(name: str):
    import jsonschema

    return jsonschema.Draft202012Validator(load_schema(name))


def header_problem(doc: object, fmt: str, version: int) -> str | None:
    """``"<json path>: <problem>"`` when ``doc`` is not an object of this format and version."""
    if not isinstance(doc, dict):
        return f"$: expected object, got {_json_type(doc)}"
    if doc.get("format") != fmt:
        return f"$.format: expected {fmt!r}, got {_short(doc.get('format'))}"
    got = doc.get("version")
    if got != version or type(got) is not int:
        if type(got) is int and got > version:
            return f"$.version: version {got} is newer than this dmpano reads ({version})"
        return f"$.version: expected {version}, got {_short(got)}"
    return None


def schema_problem(schema_name: str, doc: object) -> str | None:
    """The first schema violation of ``doc`` as ``"<json path>: <problem>"``, or None."""
    import jsonschema

    error = jsonschema.exceptions.best_match(_validator(schema_name).iter_errors(doc))
    if error is None:
        return None
    parts, problem = _describe(error)
    return f"{json_path(parts)}: {problem}"


def is_http_url(text: object) -> bool:
    """Whether ``text`` is an absolute ``http://`` or ``https://`` URL with a host.

    Anything else (``javascript:``, ``data:``, ``file:``, a relative reference, control
    characters or spaces) is refused: the viewer puts these URLs into links.
    """
    if not isinstance(text, str) or any(c.isspace() or ord(c) < 32 for c in text):
        return False
    try:
        parts = urllib.parse.urlsplit(text)
    except ValueError:
        return False
    return parts.scheme.lower() in ("http", "https") and bool(parts.hostname)


def relative_path_problem(text: str) -> str | None:
    """Why ``text`` is not a safe relative POSIX path inside a folder, or None if it is.

    Refused: absolute paths, ``..`` or empty segments, backslashes, drive letters,
    control characters.
    """
    if not text or any(ord(c) < 32 for c in text):
        return "an empty path or one with control characters"
    if "\\" in text:
        return "backslashes (use POSIX separators /)"
    if text.startswith("/") or re.match(r"^[A-Za-z]:", text):
        return "an absolute path (give it relative to the folder)"
    parts = text.split("/")
    if ".." in parts:
        return "'..' (it must stay inside the folder)"
    if any(p in ("", ".") for p in parts):
        return "empty or '.' segments"
    return None


def inside(root: Path, rel: str) -> bool:
    """Whether ``root / rel`` resolves (symbolic links followed) to a path under ``root``."""
    base = root.resolve()
    target = (root / PurePosixPath(rel)).resolve()
    return target == base or base in target.parents


def slug(text: str, fallback: str = "item") -> str:
    """An id matching :data:`ID_PATTERN` made from ``text`` (``"Main Hall"`` -> ``main-hall``)."""
    ascii_text = unicodedata.normalize("NFKD", text).encode("ascii", "ignore").decode()
    s = re.sub(r"[^a-z0-9_-]+", "-", ascii_text.lower()).strip("-_")
    s = s[:64].strip("-_")
    return s if s and ID_PATTERN.match(s) else fallback


def unique_id(base: str, taken: set[str]) -> str:
    """``base``, or ``base-2``, ``base-3`` ... whichever is not in ``taken``."""
    if base not in taken:
        return base
    n = 2
    while True:
        cand = f"{base[: 64 - len(str(n)) - 1]}-{n}"
        if cand not in taken:
            return cand
        n += 1


def document_problem(doc: object, fmt: str, version: int, schema_name: str) -> str | None:
    """:func:`header_problem`, then :func:`schema_problem`: the first problem, or None."""
    problem = header_problem(doc, fmt, version)
    return problem if problem is not None else schema_problem(schema_name, doc)
