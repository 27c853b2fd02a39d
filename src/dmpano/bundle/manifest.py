"""The bundle manifest: format name, version, JSON schema and validation.

``manifest.json`` describes everything in a bundle folder (see ``docs/bundle.md``). Its
schema ships as package data (``dmpano/bundle/manifest.schema.json``, the canonical copy;
``docs/manifest.schema.json`` is an identical copy checked by the tests).

Validation has two layers: the JSON schema (types, required keys, ranges) and a few
cross-field rules the schema cannot express (frame indices increasing, the cone's size
equal to the panorama's, the closure frame one of the frames, ...). Either way the first
problem found is reported as one line naming its JSON path, e.g.
``manifest.json: $.frames[1].status: missing; ...``.
"""

from __future__ import annotations

import datetime as _dt
import functools
import json
import math
from collections.abc import Mapping
from importlib import resources

from dmpano.errors import BundleError

#: value of the manifest's ``format`` key
FORMAT = "dmpano-bundle"
#: the manifest version this dmpano reads and writes
VERSION = 1
#: file name of the manifest inside a bundle folder
MANIFEST_NAME = "manifest.json"
#: file name of the schema, in this package and in ``docs/``
SCHEMA_NAME = "manifest.schema.json"

_ADVICE = (
    "the bundle is corrupt or was written by another dmpano version; "
    "rebuild it with `dmpano build` (or open it with the dmpano that wrote it)"
)

_JSON_TYPES = {
    type(None): "null",
    bool: "boolean",
    int: "integer",
    float: "number",
    str: "string",
    list: "array",
    tuple: "array",
    dict: "object",
}


@functools.cache
def manifest_schema() -> dict:
    """The manifest JSON schema (draft 2020-12), loaded once from the package data.

    Returns
    -------
    dict
        The parsed schema. Treat it as read-only: it is shared.
    """
    text = resources.files("dmpano.bundle").joinpath(SCHEMA_NAME).read_text(encoding="utf-8")
    return json.loads(text)


@functools.cache
def _validator():
    import jsonschema

    return jsonschema.Draft202012Validator(manifest_schema())


@functools.cache
def _fast_validator():
    """The schema compiled to Python by fastjsonschema: 4 ms a 247-frame manifest against
    90 ms for jsonschema, which a build paid three times. It only says yes or no;
    jsonschema still names the problem. The schema uses no keyword whose meaning changed
    after draft 7, so the verdicts agree (``tests/test_manifest_fuzz.py`` mutates
    manifests and compares them)."""
    import fastjsonschema

    return fastjsonschema.compile(manifest_schema())


def _schema_valid(doc: dict) -> bool:
    """Whether ``doc`` passes the schema (the fast check)."""
    import fastjsonschema

    try:
        _fast_validator()(_contours_cut(doc))
    except fastjsonschema.JsonSchemaException:
        return False
    return True


def _is_point(p: object) -> bool:
    return type(p) is list and len(p) == 2 and all(type(v) in (float, int) for v in p)


def _contours_cut(doc: dict) -> dict:
    """``doc`` with every track entry's contour cut to its first three points, when all its
    points are pairs of numbers (what the schema asks of them; bool is not a number): the
    same verdict, without the compiled validator's 40 µs a point (1.8 s on a clip with
    83 tracks). Anything else is left whole, for the validator to judge."""
    objects = doc.get("objects")
    tracks = objects.get("tracks") if isinstance(objects, dict) else None
    if not isinstance(tracks, list):
        return doc
    cut_tracks = []
    for track in tracks:
        entries = track.get("frames") if isinstance(track, dict) else None
        if not isinstance(entries, list):
            return doc
        cut = []
        for entry in entries:
            contour = entry.get("contour") if isinstance(entry, dict) else None
            if isinstance(contour, list) and len(contour) > 3 and all(map(_is_point, contour)):
                entry = {**entry, "contour": contour[:3]}
            cut.append(entry)
        cut_tracks.append({**track, "frames": cut})
    return {**doc, "objects": {**objects, "tracks": cut_tracks}}


def json_path(parts) -> str:
    """JSON path of a location given as keys and indices: ``$.frames[1].to_prev[0]``."""
    out = "$"
    for p in parts:
        if isinstance(p, int):
            out += f"[{p}]"
        elif isinstance(p, str) and p.isidentifier():
            out += f".{p}"
        else:
            out += f"[{json.dumps(str(p))}]"
    return out


def _short(value: object, limit: int = 40) -> str:
    try:
        text = json.dumps(value, allow_nan=True)
    except (TypeError, ValueError):
        text = repr(value)
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _json_type(value: object) -> str:
    for t, name in _JSON_TYPES.items():
        if type(value) is t:
            return name
    return type(value).__name__


def _describe(error) -> tuple[list, str]:
    """``(path parts, one-line problem)`` of a jsonschema ``ValidationError``."""
    parts = list(error.absolute_path)
    v, val, inst = error.validator, error.validator_value, error.instance
    if v == "required":
        missing = [k for k in val if isinstance(inst, dict) and k not in inst]
        return [*parts, missing[0] if missing else "?"], "missing"
    if v == "type":
        want = " or ".join(val) if isinstance(val, list) else val
        return parts, f"expected {want}, got {_json_type(inst)} {_short(inst)}"
    if v == "const":
        return parts, f"expected {_short(val)}, got {_short(inst)}"
    if v == "enum":
        return parts, f"expected one of {_short(val, 80)}, got {_short(inst)}"
    bounds = {
        "minimum": ">=",
        "maximum": "<=",
        "exclusiveMinimum": ">",
        "exclusiveMaximum": "<",
    }
    if v in bounds:
        return parts, f"expected a number {bounds[v]} {val}, got {_short(inst)}"
    if v in ("minItems", "maxItems"):
        n = len(inst) if isinstance(inst, list) else "?"
        word = "at least" if v == "minItems" else "at most"
        return parts, f"expected {word} {val} items, got {n}"
    if v == "pattern":
        return parts, f"expected a string matching {val}, got {_short(inst)}"
    if v == "minLength":
        return parts, f"expected a non-empty string, got {_short(inst)}"
    return parts, " ".join(str(error.message).split())[:120]


def _semantic_problem(doc: Mapping) -> tuple[list, str] | None:
    """Cross-field rules of version 1 (the schema has already passed)."""
    frames = doc["frames"]
    for t in range(1, len(frames)):
        if frames[t]["index"] <= frames[t - 1]["index"]:
            return (
                ["frames", t, "index"],
                f"frame indices must increase, got {frames[t]['index']} after "
                f"{frames[t - 1]['index']}",
            )
    for t, fr in enumerate(frames):
        if fr["in_panorama"] and fr["to_mosaic"] is None:
            return ["frames", t, "to_mosaic"], "null but in_panorama is true"
    pano = doc["panorama"]
    cone, mosaic, eq = pano["cone"], pano["mosaic"], pano["equirect"]
    projection = pano.get("projection") or {}
    if projection.get("kind") == "rotations":
        # the panorama is a cylinder reached through each frame's camera rotation; the
        # cone, when present, is the paper's head-tail geometry, kept for reference
        for t, fr in enumerate(frames):
            rot = fr.get("rotation")
            if fr["in_panorama"] and not (
                isinstance(rot, list) and len(rot) == 3 and all(len(row) == 3 for row in rot)
            ):
                return ["frames", t, "rotation"], "a 3x3 rotation is needed (projection rotations)"
        if bool(projection.get("wraps")) != bool(pano["wraps"]):
            return ["panorama", "projection", "wraps"], "differs from panorama.wraps"
    elif cone is None:
        if pano["wraps"]:
            return ["panorama", "cone"], "null but wraps is true (a 360° panorama needs its cone)"
        if eq is not None:
            return ["panorama", "equirect"], "must be null when cone is null (partial panorama)"
        for key in ("width", "height"):
            if pano[key] != mosaic[key]:
                return (
                    ["panorama", key],
                    f"a partial panorama is the conic mosaic, but {key} {pano[key]} != "
                    f"mosaic.{key} {mosaic[key]}",
                )
    else:
        for key in ("width", "height"):
            if pano[key] != cone[key]:
                return ["panorama", key], f"{pano[key]} != cone.{key} {cone[key]}"
    if pano["wraps"] and not math.isclose(pano["span_deg"], 360.0, abs_tol=1e-6):
        return ["panorama", "span_deg"], f"expected 360 when wraps is true, got {pano['span_deg']}"
    if eq is not None:
        if (
            eq["CroppedAreaLeftPixels"] + eq["CroppedAreaImageWidthPixels"]
            > eq["FullPanoWidthPixels"]
        ):
            return ["panorama", "equirect", "CroppedAreaImageWidthPixels"], (
                "the crop extends past FullPanoWidthPixels"
            )
        if (
            eq["CroppedAreaTopPixels"] + eq["CroppedAreaImageHeightPixels"]
            > eq["FullPanoHeightPixels"]
        ):
            return ["panorama", "equirect", "CroppedAreaImageHeightPixels"], (
                "the crop extends past FullPanoHeightPixels"
            )
    e = pano["closure"]["frame"]
    if e is not None and not any(fr["index"] == e for fr in frames):
        return ["panorama", "closure", "frame"], f"{e} is not the index of any frame"
    problem = _zoom_spots_problem(doc["zoom_spots"], {fr["index"] for fr in frames})
    if problem is not None:
        return problem
    return _objects_problem(doc)


def _zoom_spots_problem(spots: list, indices: set) -> tuple[list, str] | None:
    """Zoom spots (§5): unique ids, ``first <= last``, every level a frame of the segment."""
    ids = set()
    for i, spot in enumerate(spots):
        if spot["id"] in ids:
            return ["zoom_spots", i, "id"], f"{spot['id']} is not unique"
        ids.add(spot["id"])
        if spot["first"] > spot["last"]:
            return ["zoom_spots", i, "last"], f"{spot['last']} is before first {spot['first']}"
        for k, level in enumerate(spot["levels"]):
            f = level["frame"]
            if f not in indices or not spot["first"] <= f <= spot["last"]:
                return (
                    ["zoom_spots", i, "levels", k, "frame"],
                    f"{f} is not a frame of the segment {spot['first']}..{spot['last']}",
                )
    return None


def _objects_problem(doc: Mapping) -> tuple[list, str] | None:
    """Moving objects (§4): unique track ids; entries name existing frames, in order."""
    indices = {fr["index"] for fr in doc["frames"]}
    seen: set = set()
    for i, track in enumerate(doc["objects"]["tracks"]):
        if track["id"] in seen:
            return ["objects", "tracks", i, "id"], f"track id {track['id']} appears twice"
        seen.add(track["id"])
        last = -1
        for j, entry in enumerate(track["frames"]):
            where = ["objects", "tracks", i, "frames", j, "index"]
            if entry["index"] not in indices:
                return where, f"{entry['index']} is not the index of any frame"
            if entry["index"] <= last:
                return where, f"frame indices of a track must increase, got {entry['index']}"
            last = entry["index"]
    return None


#: the status of a frame whose camera the frame stride interpolated between its registered
#: neighbours (see dmpano.cameras.between)
INTERPOLATED = "interpolated"

#: deepest nesting a manifest may have (a valid one nests about 8 deep); deeper input
#: would only exhaust the recursion of the schema validator and of the consumers
MAX_DEPTH = 32
#: largest integer a manifest may hold: anything larger overflows a float or an int64
MAX_INT = 2**63 - 1


def _value_problem(doc: object) -> tuple[list, str] | None:
    """The first value no field can hold: nesting deeper than :data:`MAX_DEPTH`, an
    integer beyond :data:`MAX_INT` or a number that is not finite (``1e400`` parses as
    infinity). Iterative, so that any depth is reported rather than overflowing."""
    # each value carries its path as a linked (parent, key, depth) node, made into a list
    # only for the value reported: a contour-heavy manifest holds a million numbers
    stack: list = [(doc, None)]
    while stack:
        value, node = stack.pop()
        depth = 0 if node is None else node[2]
        if depth > MAX_DEPTH:
            return _path_of(node), f"nested deeper than {MAX_DEPTH} levels"
        if isinstance(value, bool) or value is None or isinstance(value, str):
            continue
        if isinstance(value, int) and abs(value) > MAX_INT:
            return (
                _path_of(node),
                f"an integer of {value.bit_length()} bits is too large (at most 63)",
            )
        if isinstance(value, float) and not math.isfinite(value):
            return _path_of(node), f"{value} is not a finite number"
        if isinstance(value, dict):
            stack.extend((v, (node, k, depth + 1)) for k, v in reversed(value.items()))
        elif isinstance(value, list):
            if (
                depth < MAX_DEPTH
                and all(type(v) is float for v in value)
                and all(map(math.isfinite, value))
            ):
                continue  # a point or a matrix row, all finite: checked at C speed
            stack.extend((v, (node, i, depth + 1)) for i, v in reversed(list(enumerate(value))))
    return None


def _path_of(node: tuple | None) -> list:
    """The JSON path (keys and indices) of a :func:`_value_problem` node."""
    out = []
    while node is not None:
        node, key, _ = node
        out.append(key)
    return out[::-1]


def manifest_problem(doc: object) -> str | None:
    """The first problem of ``doc`` as ``"<json path>: <problem>"``, or None if it is valid.

    The same checks as :func:`validate_manifest`, without the advice and without raising.
    """
    if not isinstance(doc, dict):
        return f"$: expected object, got {_json_type(doc)}"
    fmt = doc.get("format")
    if fmt != FORMAT:
        return f"$.format: expected {FORMAT!r}, got {_short(fmt)} (not a dmpano bundle manifest)"
    version = doc.get("version")
    if version != VERSION or type(version) is not int:
        if type(version) is int and version > VERSION:
            return (
                f"$.version: bundle version {version} is newer than this dmpano reads ({VERSION})"
            )
        return f"$.version: expected {VERSION}, got {_short(version)}"
    value = _value_problem(doc)
    if value is not None:
        return f"{json_path(value[0])}: {value[1]}"
    if not _schema_valid(doc):
        import jsonschema

        error = jsonschema.exceptions.best_match(_validator().iter_errors(doc))
        if error is not None:
            parts, problem = _describe(error)
            return f"{json_path(parts)}: {problem}"
    sem = _semantic_problem(doc)
    if sem is not None:
        return f"{json_path(sem[0])}: {sem[1]}"
    return None


def validate_manifest(doc: object, *, where: str = MANIFEST_NAME) -> None:
    """Check a manifest document against the version-1 schema and rules.

    Parameters
    ----------
    doc : object
        The parsed ``manifest.json`` (normally a dict).
    where : str
        How the message names the file, e.g. the bundle's manifest path.

    Raises
    ------
    BundleError
        One line: ``"<where>: <json path>: <problem>; the bundle is corrupt or was written
        by another dmpano version; rebuild it with `dmpano build` (...)"``. Only the first
        problem is reported.
    """
    problem = manifest_problem(doc)
    if problem is not None:
        raise BundleError(f"{where}: {problem}; {_ADVICE}")


def span_sigma_deg(panorama: Mapping) -> float | None:
    """The uncertainty (degrees) of a manifest panorama's ``span_deg``: its focal length's
    (``focal_sigma_px``) in proportion; None when it has none (a closed turn)."""
    sigma = panorama.get("focal_sigma_px")
    return None if sigma is None else panorama["span_deg"] * sigma / panorama["focal_px"]


def span_words(panorama: Mapping) -> str:
    """A manifest panorama's span as a user reads it: "about 121° ± 8°", "about 121°", or
    "at most 38°" when its focal length is only bounded from below (``focal_range_px``
    open above: a long lens, whose frames show too little perspective to measure it)."""
    span = panorama["span_deg"]
    rng = panorama.get("focal_range_px")
    if rng is not None and rng[1] is None:
        return f"at most {span:.0f}°"
    sigma = span_sigma_deg(panorama)
    return f"about {span:.0f}°" + ("" if sigma is None else f" ± {sigma:.0f}°")


def build_section(
    seconds_per_stage: Mapping[str, float] | None = None,
    config: Mapping | None = None,
    created: _dt.datetime | None = None,
) -> dict:
    """The manifest's ``build`` section for a bundle written now by this dmpano.

    Parameters
    ----------
    seconds_per_stage : mapping of str to float, optional
        Wall-clock seconds spent in each stage (``{"motion": 12.3, ...}``).
    config : mapping, optional
        The JSON-ready configuration of every stage.
    created : datetime, optional
        Creation time; default now. Naive times are taken as UTC.

    Returns
    -------
    dict
        ``dmpano_version``, ``created`` (ISO 8601 with offset, seconds), ``seconds_per_stage``,
        ``config``.
    """
    from dmpano import __version__

    when = created or _dt.datetime.now(_dt.UTC)
    if when.tzinfo is None:
        when = when.replace(tzinfo=_dt.UTC)
    return {
        "dmpano_version": __version__,
        "created": when.isoformat(timespec="seconds"),
        "seconds_per_stage": {str(k): float(v) for k, v in (seconds_per_stage or {}).items()},
        "config": dict(config or {}),
    }
