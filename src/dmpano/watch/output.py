"""What ``dmpano watch`` writes: ``events.json``, ``change_map.png`` and the events' crops,
in one folder written atomically (see ``docs/watch.md`` for the schema).

Coordinates: frame boxes in the watched video's own pixels, panorama points and
rectangles in the bundle's panorama pixels; pixel (x, y) with the origin at the centre of
the top-left pixel.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import cv2
import numpy as np

from dmpano.errors import OutputError
from dmpano.io.atomic import (
    check_apart,
    check_replaceable,
    make_incomplete_folder,
    put_in_place,
    remove_stale_folders,
    temporary_folder,
    undo_put_in_place,
)
from dmpano.io.image import imwrite
from dmpano.watch.changes import Event

FORMAT = "dmpano-watch"
VERSION = 1
EVENTS_NAME = "events.json"
#: the events over, one JSON line each, until ``events.json`` is written
_RETIRED = "retired.jsonl"


def is_events_folder(folder: Path) -> bool:
    """Whether ``folder`` is the output of an earlier ``dmpano watch``."""
    try:
        doc = json.loads((Path(folder) / EVENTS_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(doc, dict) and doc.get("format") == FORMAT


def _r(v: float, n: int = 2) -> float:
    return round(float(v), n)


def event_json(ev: Event, result) -> dict:
    """One event as ``events.json`` holds it."""
    fps = result.fps
    s = 1.0 / result.compare_scale
    doc = {
        "id": ev.id,
        "kind": ev.kind,
        "first_frame": ev.first,
        "last_frame": ev.last,
        "first_s": _r(ev.first / fps, 3),
        "last_s": _r(ev.last / fps, 3),
        "panorama_rect": [_r(v, 1) for v in ev.rect],
        "ended": ev.closed,
        **({} if ev.merged_into is None else {"merged_into": ev.merged_into}),
        "points": [
            {
                "frame": p["frame"],
                "t_s": _r(p["frame"] / fps, 3),
                "panorama": [_r(v, 1) for v in p["pano"]],
                "box": [_r(v * s, 1) for v in p["box"]],
                "area_px": round(p["area"] * s * s),
            }
            for p in ev.points
        ],
    }
    doc["frames"] = [
        {
            "index": f["index"],
            "t_s": _r(f["index"] / fps, 3),
            "sprite": f["sprite"],
            "sprite_origin": [_r(v * s, 1) for v in f["sprite_origin"]],
            "sprite_scale": _r(f["scale"] * result.compare_scale, 4),
            "panorama_xy": [_r(v, 1) for v in f["panorama_xy"]],
            "panorama_bbox": [_r(v, 1) for v in f["panorama_bbox"]],
        }
        for f in ev.frames
    ]
    return doc


def camera_json(placed) -> dict:
    if placed.camera is None:
        return {"placed": False, "reason": placed.reason}
    yaw, pitch, roll = placed.camera.angles_deg()
    return {
        "placed": True,
        "how": placed.method,
        "yaw_deg": _r(yaw, 4),
        "pitch_deg": _r(pitch, 4),
        "roll_deg": _r(roll, 4),
        "focal_px": _r(placed.camera.focal, 2),
        "zoom": _r(placed.zoom, 4),
        "zoom_level": None if placed.zoom_level is None else list(placed.zoom_level),
        "gain": _r(placed.gain, 4),
        "residual": _r(placed.residual, 2),
        "rotation": [[_r(v, 7) for v in row] for row in placed.camera.rotation],
    }


def change_map(panorama: np.ndarray, result) -> np.ndarray:
    """The panorama dimmed, each change of the scene as the video saw it (the latest of
    its fullest views, undimmed) outlined in red, the movers' tracks drawn in yellow with
    a dot where each began: (H, W, 3) uint8."""
    img = dimmed(panorama)
    for ev in result.events:
        draw_event(img, ev)
    return img


def dimmed(panorama: np.ndarray) -> np.ndarray:
    """The change map's background: the panorama at 55 % (the events stand out)."""
    return (panorama.astype(np.float32) * 0.55).astype(np.uint8)


def draw_event(img: np.ndarray, ev: Event) -> None:
    """Draw one event on the change map ``img`` in place (see :func:`change_map`)."""
    w = img.shape[1]
    if ev.kind == "change" and ev.rect:
        if ev.latest is not None:
            _paste(img, *ev.latest)
        x0, y0, x1, y1 = (round(v) for v in ev.rect)
        cv2.rectangle(img, (x0, y0), (x1, y1), (40, 40, 255), 2)
        if x1 >= w or x0 < 0:  # across the seam: its other part too
            off = -w if x1 >= w else w
            cv2.rectangle(img, (x0 + off, y0), (x1 + off, y1), (40, 40, 255), 2)
        cv2.putText(
            img, f"#{ev.id}", (x0, max(12, y0 - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
            (40, 40, 255), 1, cv2.LINE_AA,
        )  # fmt: skip
    elif ev.kind == "object" and ev.points:
        pts = np.array([p["pano"] for p in ev.points], np.float64)
        # break the line where it crosses the seam of a full turn
        cuts = np.nonzero(np.abs(np.diff(pts[:, 0])) > w / 2)[0] + 1
        for part in np.split(pts, cuts):
            cv2.polylines(img, [np.round(part).astype(np.int32)], False, (0, 220, 255), 2)
        x, y = np.round(pts[0]).astype(int)
        cv2.circle(img, (int(x), int(y)), 4, (0, 220, 255), -1)
        cv2.putText(
            img, f"#{ev.id}", (int(x) + 5, int(y) - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
            (0, 220, 255), 1, cv2.LINE_AA,
        )  # fmt: skip


def _paste(img: np.ndarray, entry: dict, crop: np.ndarray) -> None:
    """Lay a crop (BGRA) over the panorama ``img`` in place, stretched over its
    ``panorama_bbox`` (columns wrapped round a full turn)."""
    x0, y0, x1, y1 = entry["panorama_bbox"]
    w, h = round(x1 - x0) + 1, round(y1 - y0) + 1
    if w < 2 or h < 2:
        return
    big = cv2.resize(crop, (w, h), interpolation=cv2.INTER_LINEAR)
    rows = np.arange(round(y0), round(y0) + h)
    keep = (rows >= 0) & (rows < img.shape[0])
    cols = np.mod(np.arange(round(x0), round(x0) + w), img.shape[1])
    region = img[np.ix_(rows[keep], cols)].astype(np.float32)
    a = big[keep, :, 3:4].astype(np.float32) / 255.0
    region = region * (1 - a) + big[keep, :, :3].astype(np.float32) * a
    img[np.ix_(rows[keep], cols)] = np.clip(region + 0.5, 0, 255).astype(np.uint8)


def _header(result, bundle, video: str, placed_frames: int) -> dict:
    return {
        "format": FORMAT,
        "version": VERSION,
        "bundle": str(bundle.path),
        "video": video,
        "width": result.size[0],
        "height": result.size[1],
        "fps": _r(result.fps, 3),
        "frames": len(result.placed),
        "placed_frames": placed_frames,
        "seconds": _r(result.seconds, 2),
        "panorama": {
            "width": int(bundle.manifest["panorama"]["width"]),
            "height": int(bundle.manifest["panorama"]["height"]),
        },
        "change_map": "change_map.png",
    }


def write_events_json(path: Path, result, bundle, video: str, events) -> None:
    """Write ``events.json`` to ``path``, item by item: ``events`` (dicts as
    :func:`event_json` makes them, in order) and one camera per frame are never all in
    memory at once (hours of video have a million frames)."""
    placed = sum(p.camera is not None for p in result.placed)
    head = json.dumps(_header(result, bundle, video, placed), indent=1)
    with open(path, "w", encoding="utf-8") as f:
        f.write(head[:-2] + ',\n "events": [')  # the header's closing brace left open
        for k, doc in enumerate(events):
            f.write(("," if k else "") + "\n  " + json.dumps(doc, separators=(",", ":")))
        f.write('\n ],\n "cameras": [')
        for k, p in enumerate(result.placed):
            f.write(("," if k else "") + "\n  " + json.dumps(camera_json(p), separators=(",", ":")))
        f.write("\n ]\n}\n")


def events_document(result, bundle, video: str) -> dict:
    """The whole ``events.json`` as one dict (for a short watch; see
    :func:`write_events_json`)."""
    placed = sum(p.camera is not None for p in result.placed)
    return {
        **_header(result, bundle, video, placed),
        "events": [event_json(e, result) for e in result.events],
        "cameras": [camera_json(p) for p in result.placed],
    }


class EventsWriter:
    """The output folder of a watch, written as the watch goes: the crops as soon as their
    events are reported (:meth:`sink`), ``events.json`` and ``change_map.png`` at the end
    (:meth:`finish`). Everything goes into a hidden sibling folder, renamed into place
    when complete; an error or an interrupt leaves nothing (and an old output as it was).

    Parameters
    ----------
    out_dir : str or os.PathLike
    force : bool
        Replace an earlier watch output (or an empty folder).
    inputs : list of paths
        What ``out_dir`` may not be, hold or lie in (the bundle, the video).

    Raises
    ------
    OutputError
        On entering: ``out_dir`` is an input, exists without ``force``, is not a watch
        output, or its folder does not exist. Later: a file cannot be written.
    """

    def __init__(self, out_dir: str | os.PathLike, force: bool, inputs: list) -> None:
        self.out = Path(out_dir)
        self.force = force
        check_output_folder(self.out, force, inputs)
        if not self.out.parent.is_dir():
            raise OutputError(
                f"cannot write {self.out}: the folder {self.out.parent} does not exist"
            )
        self.tmp = temporary_folder(self.out, "watch-tmp")
        self.old = temporary_folder(self.out, "watch-old")
        self._map: np.ndarray | None = None
        #: (id, kind, first, last, panorama rect) of every event written so far
        self.summary: list = []

    def __enter__(self) -> EventsWriter:
        try:
            make_incomplete_folder(self.tmp)
            (self.tmp / "crops").mkdir()
        except OSError as exc:
            undo_put_in_place(self.tmp, self.old, self.out)
            raise OutputError(f"cannot write {self.out}: {exc.strerror or exc}") from exc
        return self

    def sink(self, ev: Event, frame: int, crop: np.ndarray) -> str:
        """Write one crop; its name relative to the output folder."""
        name = f"crops/event{ev.id}_{frame:06d}.png"
        imwrite(self.tmp / name, crop)
        return name

    def retire(self, ev: Event, result, bundle) -> None:
        """An event is over: its entry goes to disk, its marks onto the change map, and
        only a line of it stays in memory (:attr:`summary`), so that hours of events keep
        memory flat."""
        if self._map is None:
            self._map = dimmed(bundle.panorama_image())
        draw_event(self._map, ev)
        with open(self.tmp / _RETIRED, "a", encoding="utf-8") as f:
            f.write(json.dumps(event_json(ev, result), separators=(",", ":")) + "\n")
        self.summary.append((ev.id, ev.kind, ev.first, ev.last, list(ev.rect)))

    def finish(self, result, bundle, video: str) -> Path:
        """Write ``change_map.png`` and ``events.json`` (the retired events and those of
        ``result``) and put the folder in place."""
        try:
            img = self._map if self._map is not None else dimmed(bundle.panorama_image())
            for ev in result.events:
                draw_event(img, ev)
                self.summary.append((ev.id, ev.kind, ev.first, ev.last, list(ev.rect)))
            self.summary.sort()
            imwrite(self.tmp / "change_map.png", img)
            retired = self.tmp / _RETIRED
            live = {ev.id: ev for ev in result.events}

            def events():
                # the retired events (written as they ended) and the open ones, by id
                where = []
                if retired.exists():
                    with open(retired, "rb") as f:
                        offset = 0
                        for line in f:
                            where.append((json.loads(line)["id"], offset))
                            offset += len(line)
                where += [(k, None) for k in live]
                with open(retired if retired.exists() else os.devnull, "rb") as f:
                    for k, offset in sorted(where):
                        if offset is None:
                            yield event_json(live[k], result)
                        else:
                            f.seek(offset)
                            yield json.loads(f.readline())

            write_events_json(self.tmp / EVENTS_NAME, result, bundle, video, events())
            retired.unlink(missing_ok=True)
            check_replaceable(self.out, self.force, is_events_folder, "a watch output")
            put_in_place(self.tmp, self.out, self.old)
        except OSError as exc:
            undo_put_in_place(self.tmp, self.old, self.out)
            raise OutputError(
                f"cannot write {self.out}: {exc.strerror or exc}; check the free space and "
                "the permissions of the output folder"
            ) from exc
        shutil.rmtree(self.old, ignore_errors=True)
        return self.out

    def __exit__(self, kind, exc, tb) -> None:
        if self.tmp.exists():  # not finished: an error, an interrupt
            undo_put_in_place(self.tmp, self.old, self.out)


def write_events(
    result, bundle, video: str, out_dir: str | os.PathLike, force: bool = False
) -> Path:
    """Write a finished watch (its events holding their crops, no sink) into ``out_dir``
    at once; see :class:`EventsWriter`."""
    with EventsWriter(out_dir, force, [bundle.path, video]) as w:
        for ev in result.events:
            ev.frames += [{**e, "sprite": w.sink(ev, e["index"], c)} for e, c in ev.held]
            ev.held = []
        return w.finish(result, bundle, video)


def check_output_folder(out: Path, force: bool, inputs: list) -> None:
    """Refuse an output that is, holds or lies in an input, or that may not be replaced."""
    check_apart(out, inputs)
    remove_stale_folders(out, "watch-tmp", "watch-old")
    check_replaceable(out, force, is_events_folder, "a watch output")
