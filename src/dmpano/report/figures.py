"""The report's images: the chosen pairs as the paper's modeling system shows them (§6,
Fig. 10: two successive frames, the block motion vectors over the first, their difference
image), the head-tail match, thumbnails of the outputs, and the motion plots (SVG).

Pair thumbnails are JPEG files in ``BUNDLE/report/`` (so that ``dmpano report`` can
rebuild the page without the source video); the page inlines them.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from dmpano.errors import InputError
from dmpano.io import atomic_write_text, imread, imwrite
from dmpano.mosaic.closure import match_histogram, match_return
from dmpano.motion import MotionConfig, register_pair
from dmpano.motion.debug import diff_image, draw_block_vectors, initial_motion, to_bgr
from dmpano.motion.pair import Prepared, prepare, residual
from dmpano.report.config import ReportConfig
from dmpano.report.data import SERIES

#: folder of the thumbnails inside the bundle
THUMB_DIR = "report"
#: the images of one pair, in the order shown
PAIR_KINDS = ("prev", "cur", "flow", "diff_before", "diff_after")
_INDEX = "index.json"

FrameReader = Callable[[int], np.ndarray]


def resize_to_width(img: np.ndarray, width: int, height: int | None = None) -> np.ndarray:
    """``img`` scaled to fit ``width`` x ``height`` (default a square; aspect kept, never
    enlarged), so that a portrait frame costs no more than a landscape one."""
    h, w = img.shape[:2]
    scale = min(width / w, (width if height is None else height) / h)
    if scale >= 1.0:
        return img
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA)


def _motion_config(manifest: dict) -> MotionConfig:
    """The build's motion configuration (unknown keys of another version dropped)."""
    stored = (manifest["build"].get("config") or {}).get("motion") or {}
    known = MotionConfig().to_dict()
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in stored.items() if k in known}
    try:
        return MotionConfig(**kw)
    except Exception:  # a config this version refuses: the defaults still draw the vectors
        return MotionConfig()


def _mad(ref: Prepared, cur: Prepared, m: np.ndarray | None) -> float | None:
    """Mean absolute grey difference over the overlap after ``m`` (current -> reference),
    as the motion stage measures ``residual_sad``."""
    if m is None:
        return None
    mad, _, _ = residual(ref, cur, m)
    return float(mad) if np.isfinite(mad) else None


def pair_images(
    ref: np.ndarray,
    cur: np.ndarray,
    final: np.ndarray,
    config: MotionConfig,
    thumb_width: int,
    before_is_rejected: bool = False,
    ref_shown: np.ndarray | None = None,
) -> tuple[dict[str, np.ndarray], dict]:
    """The five thumbnails of one pair and their figures.

    The pair is registered again (``register_pair``) for its block vectors and its initial
    match; the "after" difference uses ``final``, the motion the build kept.

    Parameters
    ----------
    ref, cur : ndarray (H, W, 3) uint8
        Reference (previous) and current frame, BGR.
    final : ndarray (3, 3)
        The build's motion current pixel -> reference pixel.
    before_is_rejected : bool
        For a corrected pair: "before" is the match the correction replaced (what a
        registration without the history finds), not the initial block match.
    ref_shown : ndarray, optional
        What to show as the reference (default ``ref``; the closure shows frame E as read,
        ``ref`` being it after histogram specification).

    Returns
    -------
    (dict, dict)
        Kind (see :data:`PAIR_KINDS`) -> BGR thumbnail; ``before`` (label),
        ``residual_before`` / ``residual_after`` (grey levels, None when unknown),
        ``blocks`` and ``inliers`` of the re-registration.
    """
    h, w = ref.shape[:2]
    pref, pcur = prepare(ref, config), prepare(cur, config)
    again = register_pair(pref, pcur, config)
    if before_is_rejected:
        before = again.to_prev if again.ok else None
        label = "the match correction replaced"
    else:
        before = initial_motion(again, w, h)
        label = "initial block match, before refinement"
    shown = ref if ref_shown is None else ref_shown
    small = resize_to_width(to_bgr(shown), thumb_width)
    blank = np.zeros_like(small)
    images = {
        "prev": small,
        "cur": resize_to_width(to_bgr(cur), thumb_width),
        "flow": draw_block_vectors(small, again, (w, h)),
        "diff_before": blank
        if before is None
        else resize_to_width(diff_image(ref, cur, before), thumb_width),
        "diff_after": resize_to_width(diff_image(ref, cur, final), thumb_width),
    }
    weights = (again.diagnostics.get("initial") or {}).get("weights")
    info = {
        "before": label if before is not None else "no initial match",
        "residual_before": _mad(pref, pcur, before),
        "residual_after": _mad(pref, pcur, final),
        "blocks": None if weights is None else len(weights),
        "inliers": None if weights is None else int((np.asarray(weights) > 0.05).sum()),
        "reregistered_status": again.status.value,
    }
    return images, info


class Thumbnails:
    """The thumbnails of ``BUNDLE/report/``: reused when present, made when the frames
    can be read, else reported missing.

    Parameters
    ----------
    root : Path
        The bundle folder (or the writer's temporary folder during a build).
    frames : callable(index) -> ndarray, or None
        Reads an input frame (BGR); None when the source is gone.
    refresh : bool
        Make every thumbnail again even when present.
    """

    def __init__(self, root: Path, frames: FrameReader | None, refresh: bool = False) -> None:
        self.root = Path(root)
        self.dir = self.root / THUMB_DIR
        self.frames = frames
        self.refresh = refresh
        self.index: dict = {"pairs": {}, "closure": None}
        f = self.dir / _INDEX
        if f.is_file() and not refresh:
            with contextlib.suppress(ValueError):  # a damaged index: make the figures again
                self.index.update(json.loads(f.read_text(encoding="utf-8")))
        self._cache: dict[int, np.ndarray] = {}

    def _read(self, index: int) -> np.ndarray:
        if index not in self._cache:
            if len(self._cache) > 8:
                self._cache.clear()
            self._cache[index] = self.frames(index)
        return self._cache[index]

    def _paths(self, stem: str) -> dict[str, str]:
        return {k: f"{THUMB_DIR}/{stem}_{k}.jpg" for k in PAIR_KINDS}

    def _have(self, paths: dict[str, str]) -> bool:
        return not self.refresh and all((self.root / p).is_file() for p in paths.values())

    def _save(self, paths: dict[str, str], images: dict[str, np.ndarray], quality: int) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        for k, p in paths.items():
            imwrite(self.root / p, images[k], [cv2.IMWRITE_JPEG_QUALITY, quality])

    def pair(self, manifest: dict, position: int, config: ReportConfig) -> dict:
        """Thumbnails of pair (position - 1, position): ``images`` (kind -> path) or
        ``missing`` (why), plus the figures of :func:`pair_images`."""
        frames = manifest["frames"]
        entry = frames[position]
        stem = f"pair_{int(entry['index']):05d}"
        paths = self._paths(stem)
        meta = self.index["pairs"].get(str(entry["index"]))
        made_for = {"status": entry["status"], "corrected": bool(entry.get("corrected"))}
        if self._have(paths) and meta is not None and meta.get("made_for") == made_for:
            return {"images": paths, **meta}
        if self.frames is None:
            return {"missing": "the source frames are not available"}
        try:
            ref = self._read(int(frames[position - 1]["index"]))
            cur = self._read(int(entry["index"]))
            images, meta = pair_images(
                ref,
                cur,
                np.array(entry["to_prev"], np.float64),
                _motion_config(manifest),
                config.thumb_width,
                before_is_rejected=bool(entry.get("corrected")),
            )
        except Exception as exc:  # one unreadable frame costs its figure, not the report
            return {"missing": f"cannot make its images: {' '.join(str(exc).split())}"}
        meta["made_for"] = made_for
        self._save(paths, images, config.jpeg_quality)
        self.index["pairs"][str(entry["index"])] = meta
        return {"images": paths, **meta}

    def closure(self, manifest: dict, config: ReportConfig) -> dict | None:
        """Thumbnails of the head-tail match (frame E against frame 0, as §3.3.1 matches
        them: E after histogram specification to frame 0); None for a partial pan."""
        e = manifest["panorama"]["closure"]["frame"]
        if e is None:
            return None
        paths = self._paths("closure")
        meta = self.index.get("closure")
        made_for = {"frame": int(e), "first": int(manifest["frames"][0]["index"])}
        if self._have(paths) and meta is not None and meta.get("made_for") == made_for:
            return {"images": paths, **meta}
        if self.frames is None:
            return {"missing": "the source frames are not available"}
        try:
            first = self._read(int(manifest["frames"][0]["index"]))
            late = self._read(int(e))
            spec = match_histogram(late, first)
            cfg = _motion_config(manifest)
            # matched as the build matched it (from the features, read as a rotation)
            focal = float(manifest["panorama"]["focal_px"])
            match = match_return(first, late, int(e), [focal], cfg)
            m_e1 = np.eye(3) if match is None else match.m_e1  # frame 0 px -> frame E px
            images, meta = pair_images(spec, first, m_e1, cfg, config.thumb_width, ref_shown=late)
        except Exception as exc:
            return {"missing": f"cannot make its images: {' '.join(str(exc).split())}"}
        meta["made_for"] = made_for
        meta["match_status"] = "no_overlap" if match is None else "ok"
        ok = match is not None and math.isfinite(match.residual_sad)
        meta["match_residual_sad"] = float(match.residual_sad) if ok else None
        self._save(paths, images, config.jpeg_quality)
        self.index["closure"] = meta
        return {"images": paths, **meta}

    def save_index(self) -> None:
        """Write ``report/index.json`` (the figures of the stored thumbnails)."""
        if self.dir.is_dir():
            text = json.dumps(self.index, indent=1, allow_nan=False) + "\n"
            atomic_write_text(self.dir / _INDEX, text)


#: outline colours (BGR) of the frames marked on the panorama, by why they were chosen
MARK_COLOURS = {
    "failed": (40, 40, 198),
    "corrected": (0, 108, 239),
    "worst": (0, 190, 255),
    "closure": (168, 95, 31),
}


def frame_outlines(root: Path, manifest: dict, chosen: list[dict]) -> list[dict]:
    """Where the chosen frames (and the closing frame) lie in the panorama.

    Returns
    -------
    list of dict
        ``index``, ``kind`` (a key of :data:`MARK_COLOURS`), ``centre`` (panorama pixel
        of the frame's centre) and ``outline`` (panorama pixels of the frame's border,
        (K, 2) as lists). Empty when the bundle's geometry cannot be read.
    """
    from dmpano.bundle import Bundle
    from dmpano.geometry import image_centre

    try:
        bundle = Bundle(Path(root), manifest)
        w, h = manifest["source"]["width"], manifest["source"]["height"]
        k = 12
        xs, ys = np.linspace(0, w - 1, k), np.linspace(0, h - 1, k)
        border = np.concatenate(
            [
                np.column_stack([xs, np.zeros(k)]),
                np.column_stack([np.full(k, w - 1.0), ys]),
                np.column_stack([xs[::-1], np.full(k, h - 1.0)]),
                np.column_stack([np.zeros(k), ys[::-1]]),
            ]
        )
        marks = []
        for c in chosen:
            why = " ".join(c["why"])
            kind = next(k for k in ("failed", "corrected", "worst") if k in why)
            marks.append((c["position"], c["index"], kind))
        e = manifest["panorama"]["closure"]["frame"]
        if e is not None:
            pos = [int(f["index"]) for f in manifest["frames"]].index(int(e))
            marks.append((pos, int(e), "closure"))
        out = []
        for t, index, kind in marks:
            centre = bundle.frame_to_panorama(t, np.array([image_centre(w, h)]))[0]
            outline = bundle.frame_to_panorama(t, border)
            out.append(
                {
                    "index": int(index),
                    "kind": kind,
                    "centre": [float(v) for v in centre],
                    "outline": [[float(a), float(b)] for a, b in outline],
                }
            )
        return out
    except Exception:  # a geometry this version cannot read: the thumbnail stays unmarked
        return []


def _draw_outlines(img: np.ndarray, outlines: list[dict], scale: float, width: int) -> None:
    """Draw the outlines (panorama pixels) on the thumbnail ``img`` (``scale`` of it),
    split where they cross the seam of a wrapping panorama (``width`` px)."""
    for o in outlines:
        pts = np.array(o["outline"]) * scale
        colour = MARK_COLOURS[o["kind"]]
        jumps = np.flatnonzero(np.abs(np.diff(pts[:, 0])) > 0.5 * width * scale) + 1
        for run in np.split(pts, jumps):
            if len(run) > 1:
                cv2.polylines(img, [np.round(run).astype(np.int32)], False, colour, 1, cv2.LINE_AA)
        cx, cy = (np.array(o["centre"]) * scale).round().astype(int)
        cv2.putText(
            img,
            str(o["index"]),
            (int(cx) - 8, int(cy)),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.4,
            colour,
            1,
            cv2.LINE_AA,
        )


def output_thumbnails(
    root: Path, manifest: dict, config: ReportConfig, outlines: list[dict] | None = None
) -> list[dict]:
    """``title``, ``jpeg`` (bytes) or ``missing`` for the bundle's images: the conic mosaic,
    the panorama (with ``outlines`` drawn, see :func:`frame_outlines`), the dynamic mosaic
    and every zoom level (when present)."""
    pano = manifest["panorama"]
    wide = (config.mosaic_width, config.mosaic_width // 4)  # a tall partial pan stays small
    items = [
        ("conic mosaic (§3.2)", pano["mosaic"]["image"], wide),
        ("360° panorama (§3.3)" if pano["wraps"] else "partial panorama", pano["image"], wide),
    ]
    dyn = (manifest.get("objects") or {}).get("dynamic_mosaic")
    if dyn:
        items.append(("dynamic mosaic (§4)", dyn, wide))
    for z in manifest.get("zoom_spots") or []:
        for n, lv in enumerate(z.get("levels") or []):
            if lv.get("image"):
                title = (
                    f"zoom spot {z.get('id')} level {n} (frame {lv.get('frame')}, "
                    f"scale {lv.get('scale', float('nan')):.2f})"
                )
                items.append((title, lv["image"], (config.thumb_width, config.thumb_width)))
    out = []
    for title, name, (width, height) in items:
        try:  # dmpano's imread takes any file name (cv2.imread crashes on non-UTF-8 ones)
            img = imread(Path(root) / name)
        except InputError:
            img = None
        if img is None:
            out.append({"title": title, "file": name, "missing": "file missing or unreadable"})
            continue
        small = resize_to_width(img, width, height)
        if name == pano["image"] and outlines:
            _draw_outlines(small, outlines, small.shape[1] / img.shape[1], img.shape[1])
        ok, buf = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, config.jpeg_quality])
        out.append({"title": title, "file": name, "jpeg": buf.tobytes() if ok else b""})
    return out


# ---- the plots ------------------------------------------------------------------------


def motion_plot_svg(data: dict) -> str:
    """The per-frame plots as one inline SVG element.

    One panel per series of :data:`dmpano.report.data.SERIES` plus an event strip
    (failed pairs, corrections, zoom segments, moving objects). Each series' line has the
    SVG id ``series-<key>``; its vertices are the finite values, one per frame (path
    simplification is off, so the SVG holds exactly the plotted numbers).
    """
    import matplotlib
    from matplotlib.figure import Figure  # no pyplot: no GUI backend, no global state

    s = data["series"]
    x = np.array(s["index"], dtype=np.float64)
    failed = [f["index"] for f in data["failed"]]
    corrected = data["corrected"]
    zooms = data["zoom_segments"]
    objects = data["object_frames"]
    rc = {"svg.fonttype": "none", "path.simplify": False, "svg.hashsalt": "dmpano-report"}
    with matplotlib.rc_context(rc):
        fig = Figure(figsize=(11, 1.45 * (len(SERIES) + 1)), layout="constrained")
        axes = fig.subplots(len(SERIES) + 1, 1, sharex=True)
        for ax, (key, label) in zip(axes, SERIES, strict=False):
            y = np.array([np.nan if v is None else v for v in s[key]], dtype=np.float64)
            (line,) = ax.plot(x, y, lw=0.9, color="#1f5fa8")
            line.set_gid(f"series-{key}")
            ax.set_ylabel(label, fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(True, lw=0.3, alpha=0.5)
            for a, b in ((z["first"], z["last"]) for z in zooms):
                ax.axvspan(a, b, color="#7b3fa0", alpha=0.12, lw=0)
            for i in failed:
                ax.axvline(i, color="#c62828", lw=0.6, alpha=0.6)
            if key == "residual_sad" and corrected:
                pos = {int(v): k for k, v in enumerate(s["index"])}
                cy = [y[pos[c]] for c in corrected if c in pos]
                ax.plot(corrected[: len(cy)], cy, "o", ms=3.5, mfc="none", color="#ef6c00")
        ev = axes[-1]
        rows = ["failed", "corrected", "zoom", *[f"object {k}" for k in objects]]
        ev.set_yticks(range(len(rows)), rows, fontsize=7)
        ev.set_ylim(-0.6, len(rows) - 0.4)
        ev.invert_yaxis()
        if failed:
            ev.plot(failed, [0] * len(failed), "|", ms=9, color="#c62828", mew=1.5)
        if corrected:
            ev.plot(corrected, [1] * len(corrected), "|", ms=9, color="#ef6c00", mew=1.5)
        for z in zooms:
            ev.plot([z["first"], z["last"]], [2, 2], "-", lw=5, color="#7b3fa0")
        for r, idx in enumerate(objects.values(), 3):
            if idx:
                ev.plot(idx, [r] * len(idx), "|", ms=7, color="#2e7d32")
        ev.set_xlabel("input frame", fontsize=8)
        ev.tick_params(labelsize=7)
        ev.grid(True, axis="x", lw=0.3, alpha=0.5)
        if len(x):
            ev.set_xlim(x.min() - 0.5, x.max() + 0.5)
        buf = io.StringIO()
        fig.savefig(buf, format="svg", metadata={"Date": None})
    svg = buf.getvalue()
    svg = svg[svg.index("<svg") :]  # drop the XML prolog and doctype: inline SVG
    return re.sub(
        r'<svg([^>]*?) width="[^"]*" height="[^"]*"', r'<svg\1 width="100%"', svg, count=1
    )
