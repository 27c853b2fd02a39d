"""A watch's events on the site (``dmpano view BUNDLE --events EVENTS_DIR``).

The folder ``dmpano watch`` writes (``docs/watch.md``) is checked where it enters: it must
be a watch output whose ``events.json`` is well formed and was made against the bundle it
is shown on (the same panorama size). The site then serves, under ``/events/``, the
``events.json`` the viewer reads (the events, without the per-frame cameras and the frame
boxes) and the files it names that exist: ``change_map.png`` and the crops. A named crop
that is missing is not an error: it is left out with a warning, and the viewer names it
in its banner while the rest plays.
"""

from __future__ import annotations

import functools
import json
import sys
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path, PurePosixPath

from dmpano.bundle.jsonfile import header_problem, inside, read_json, relative_path_problem
from dmpano.bundle.manifest import _describe, json_path
from dmpano.errors import BundleError, InputError

#: the watch's format (dmpano.watch.output.FORMAT and VERSION, spelled here so that
#: showing a site does not import the watch and OpenCV's video backends)
FORMAT = "dmpano-watch"
VERSION = 1
EVENTS_JSON = "events.json"
#: the URL folder of the events on the site
URL_PREFIX = "events/"
#: what a crop or the change map may be: the site serves images from the folder, no more
_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".webp")
#: the fix for a folder that is not a watch output
_PASS_A_WATCH = "pass the folder written by `dmpano watch BUNDLE VIDEO -o EVENTS_DIR`"
#: the fix for a damaged events.json
_WATCH_AGAIN = "write it again with `dmpano watch BUNDLE VIDEO -o EVENTS_DIR`"


@dataclass
class WatchEvents:
    """A checked events folder and what of it the site serves.

    Attributes
    ----------
    folder : Path
        The events folder as given.
    doc : dict
        The ``events.json`` the viewer reads (see :func:`viewer_events`).
    files : dict of str to Path
        Every file the site serves beside it: path relative to the folder -> file; only
        the change map and crops that ``events.json`` names and that exist.
    missing : list of str
        The named files that do not exist (relative paths), in the order named.
    """

    folder: Path
    doc: dict
    files: dict[str, Path] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)

    @property
    def json_bytes(self) -> bytes:
        return json.dumps(self.doc, separators=(",", ":"), ensure_ascii=False).encode("utf-8")

    def resolve(self, rel: str) -> Path | bytes | None:
        """What the site serves at ``/events/<rel>``, or None."""
        if rel == EVENTS_JSON:
            return self.json_bytes
        p = self.files.get(rel)
        return p if p is not None and p.is_file() else None


@functools.cache
def _validator():
    import jsonschema

    text = resources.files("dmpano.view").joinpath("events.schema.json").read_text("utf-8")
    return jsonschema.Draft202012Validator(json.loads(text))


def _schema_problem(doc: object) -> str | None:
    import jsonschema

    error = jsonschema.exceptions.best_match(_validator().iter_errors(doc))
    if error is None:
        return None
    parts, problem = _describe(error)
    return f"{json_path(parts)}: {problem}"


def _path_problem(rel: str) -> str | None:
    why = relative_path_problem(rel)
    if why is not None:
        return f"expected a path inside the folder, got {rel!r} ({why})"
    if not rel.lower().endswith(_IMAGE_SUFFIXES):
        return f"expected an image file ({', '.join(_IMAGE_SUFFIXES)}), got {rel!r}"
    return None


def _semantic_problem(doc: dict) -> str | None:
    """Cross-field rules the schema cannot say: unique ids, ordered spans and rectangles,
    file names inside the folder."""
    if isinstance(doc.get("change_map"), str):
        why = _path_problem(doc["change_map"])
        if why is not None:
            return f"$.change_map: {why}"
    seen: set[int] = set()
    for k, ev in enumerate(doc["events"]):
        at = f"$.events[{k}]"
        if ev["id"] in seen:
            return f"{at}.id: the id {ev['id']} is used twice"
        seen.add(ev["id"])
        if ev["last_frame"] < ev["first_frame"]:
            return f"{at}.last_frame: {ev['last_frame']} is before first_frame {ev['first_frame']}"
        x0, y0, x1, y1 = ev["panorama_rect"]
        if x1 < x0 or y1 < y0:
            return f"{at}.panorama_rect: expected [x0, y0, x1, y1] with x0 <= x1, y0 <= y1"
        for j, f in enumerate(ev.get("frames", [])):
            why = _path_problem(f["sprite"])
            if why is not None:
                return f"{at}.frames[{j}].sprite: {why}"
    return None


def _r(v: float) -> float:
    return float(v)  # as the watch wrote it (to 0.1 px)


def viewer_events(doc: dict) -> dict:
    """What the viewer reads of a checked ``events.json``: the video's name, size, rate
    and length, the panorama size, the change map and each event with its points (frame,
    time, place in the panorama) and crops (frame, sprite, place).

    The rest (the cameras of every frame, the frame boxes and areas, the local paths of
    the bundle and the video) serves the watch's reader, not the view, and grows with
    the video: an hour of it is some 30 MB of cameras.
    """
    fps = float(doc["fps"])

    def seconds(ev: dict, key: str, frame: int) -> float:
        v = ev.get(key)
        return float(v) if isinstance(v, int | float) else round(frame / fps, 3)

    events = []
    for ev in doc["events"]:
        events.append(
            {
                "id": int(ev["id"]),
                "kind": ev["kind"],
                "first_frame": int(ev["first_frame"]),
                "last_frame": int(ev["last_frame"]),
                "first_s": seconds(ev, "first_s", ev["first_frame"]),
                "last_s": seconds(ev, "last_s", ev["last_frame"]),
                "ended": bool(ev.get("ended", True)),
                "panorama_rect": [_r(v) for v in ev["panorama_rect"]],
                "points": [
                    {"frame": int(p["frame"]), "panorama": [_r(v) for v in p["panorama"]]}
                    for p in ev.get("points", [])
                ],
                "frames": [
                    {
                        "index": int(f["index"]),
                        "sprite": f["sprite"],
                        "panorama_xy": [_r(v) for v in f["panorama_xy"]],
                        "panorama_bbox": [_r(v) for v in f["panorama_bbox"]],
                    }
                    for f in ev.get("frames", [])
                ],
            }
        )
    return {
        "format": FORMAT,
        "version": VERSION,
        # the name only: an exported site does not tell where the video lay on this disk
        "video": PurePosixPath(str(doc.get("video", "")).replace("\\", "/")).name,
        "width": doc.get("width"),
        "height": doc.get("height"),
        "fps": fps,
        "frames": int(doc["frames"]),
        "placed_frames": doc.get("placed_frames"),
        "panorama": {k: int(doc["panorama"][k]) for k in ("width", "height")},
        "change_map": doc.get("change_map"),
        "events": events,
    }


def watched_bundle(folder: str | Path) -> str | None:
    """The bundle an events folder says it was watched against (as given to the watch),
    or None when that cannot be read (for a message only: nothing is checked here)."""
    try:
        doc = json.loads((Path(folder) / EVENTS_JSON).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):
        return None
    named = doc.get("bundle") if isinstance(doc, dict) else None
    return named if isinstance(named, str) and named else None


def load_events(folder: str | Path, bundle: Path, manifest: dict) -> WatchEvents:
    """Check the events folder ``folder`` for the bundle ``bundle`` (its ``manifest``).

    Parameters
    ----------
    folder : str or Path
        A folder written by ``dmpano watch``.
    bundle : Path
        The bundle it is shown on (for the messages).
    manifest : dict
        That bundle's manifest (its panorama's size is compared with the watch's).

    Returns
    -------
    WatchEvents
        The viewer's ``events.json`` and the files to serve; a warning on stderr names the
        files ``events.json`` names that are missing.

    Raises
    ------
    InputError
        One line naming the problem and the fix: not a folder, no ``events.json``, not
        valid JSON, not a watch output (or a newer version), a malformed field (named by
        its JSON path), or a watch made against another bundle.
    """
    folder = Path(folder)
    file = folder / EVENTS_JSON
    if not folder.is_dir():
        raise InputError(f"--events: {folder} is not a folder; {_PASS_A_WATCH}")
    if not file.is_file():
        raise InputError(
            f"--events: {folder} is not the output of `dmpano watch` (it has no "
            f"{EVENTS_JSON}); {_PASS_A_WATCH}"
        )
    try:
        doc = read_json(file, _WATCH_AGAIN)
    except BundleError as exc:
        raise InputError(f"--events: {exc}") from None
    except RecursionError:
        raise InputError(f"--events: {file} is nested too deeply; {_WATCH_AGAIN}") from None
    problem = header_problem(doc, FORMAT, VERSION)
    if problem is not None:
        if problem.startswith("$.version") and "newer" in problem:
            raise InputError(f"--events: {file}: {problem}; upgrade dmpano to show it")
        raise InputError(
            f"--events: {file} is not the output of `dmpano watch` ({problem}); {_PASS_A_WATCH}"
        )
    problem = _schema_problem(doc) or _semantic_problem(doc)
    if problem is not None:
        raise InputError(f"--events: {file}: {problem}; {_WATCH_AGAIN}")
    size = (int(doc["panorama"]["width"]), int(doc["panorama"]["height"]))
    ours = (int(manifest["panorama"]["width"]), int(manifest["panorama"]["height"]))
    if size != ours:
        given = doc.get("bundle")
        against = f" (events.json names the bundle {given!r})" if isinstance(given, str) else ""
        raise InputError(
            f"--events: {folder} was watched against another bundle{against}: its panorama is "
            f"{size[0]}x{size[1]} px, {bundle}'s is {ours[0]}x{ours[1]}; show it with the "
            f"bundle it was made against, or watch this one: `dmpano watch {bundle} VIDEO "
            "-o EVENTS_DIR`"
        )
    out = WatchEvents(folder=folder, doc=viewer_events(doc))
    named = [doc["change_map"]] if isinstance(doc.get("change_map"), str) else []
    named += [f["sprite"] for ev in doc["events"] for f in ev.get("frames", [])]
    named = list(dict.fromkeys(named))  # each once, in the order named
    for rel in named:
        p = folder.joinpath(*PurePosixPath(rel).parts)
        try:
            ok = p.is_file() and inside(folder, rel)  # a link out of the folder is missing
        except (OSError, RuntimeError):  # a link loop (RuntimeError before 3.13)
            ok = False
        if ok:
            out.files[rel] = p.resolve()
        else:
            out.missing.append(rel)
    if out.missing:
        if out.doc["change_map"] in out.missing:
            out.doc["change_map"] = None  # the viewer links it only when it is there
        n, first = len(out.missing), out.missing[0]
        print(
            f"dmpano: warning: --events: {n} of the {len(named)} files {file} names "
            f"{'is' if n == 1 else 'are'} missing ({first}{', ...' if n > 1 else ''}); the "
            "viewer names them and shows the rest (`dmpano watch` again writes them all)",
            file=sys.stderr,
        )
    return out
