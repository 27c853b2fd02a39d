"""The build report (issue 7): ``report.html`` in the bundle, one self-contained page.

It shows what the paper's modeling system (§6, Fig. 10) showed its operator — two
successive frames, the optical flow over one, their difference image, the mosaic — for
the frames worth a look, and plots of the motion over every frame, the head-tail closure,
the outputs, time and memory per stage, and a banner of what went wrong and where.

Public API
----------
ReportConfig : frozen dataclass (thumbnail sizes, how many frames are shown ...).
write_report(bundle_dir, config, frames=None, ...) -> Path : write ``report.html``.
report_data(manifest, config) -> dict : the page's data block, from the manifest alone.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from dmpano.io import atomic_write_text
from dmpano.report.config import ReportConfig
from dmpano.report.data import (
    choose_frames,
    corrected_pairs,
    failed_pairs,
    object_frames,
    problems,
    series,
    stages,
    versions,
    worst_pairs,
    zoom_segments,
)

REPORT_NAME = "report.html"

__all__ = ["REPORT_NAME", "ReportConfig", "report_data", "source_reader", "write_report"]


def report_data(manifest: dict, config: ReportConfig = ReportConfig()) -> dict:
    """Everything the page shows that comes from the manifest alone (JSON-ready).

    Returns
    -------
    dict
        ``series`` (see :func:`dmpano.report.data.series`), ``failed``, ``corrected``,
        ``worst`` (input frame numbers of the largest residuals, largest first),
        ``chosen`` (the pairs shown with images), ``zoom_segments``, ``object_frames``,
        ``closure`` (the manifest's), ``problems`` (the banner), ``stages``, ``versions``.
    """
    frames = manifest["frames"]
    return {
        "series": series(manifest),
        "failed": failed_pairs(manifest),
        "corrected": corrected_pairs(manifest),
        "worst": [int(frames[t]["index"]) for t in worst_pairs(manifest, config.worst_frames)],
        "chosen": choose_frames(manifest, config),
        "zoom_segments": zoom_segments(manifest),
        "object_frames": object_frames(manifest),
        "closure": dict(manifest["panorama"]["closure"]),
        "problems": problems(manifest, config),
        "stages": stages(manifest),
        "versions": versions(),
        "config": config.to_dict(),
    }


def source_reader(
    manifest: dict, bundle_dir: Path, source: str | os.PathLike | None = None
) -> tuple[Callable[[int], np.ndarray] | None, str | None]:
    """A reader of the build's input frames, or None and why not.

    ``source`` overrides the manifest's ``source.path``; a relative path is tried from
    the working folder, then from the bundle's folder.
    """
    from dmpano.io import open_frames

    given = Path(source) if source is not None else Path(str(manifest["source"]["path"]))
    tries = [given] if given.is_absolute() else [given, Path(bundle_dir) / given]
    path = next((p for p in tries if p.exists()), None)
    if path is None:
        return None, f"the source {given} is not found (moved or deleted)"
    try:
        src = open_frames(path)
    except Exception as exc:
        return None, f"the source {path} cannot be opened: {' '.join(str(exc).split())}"
    info = manifest["source"]
    w, h = info["width"], info["height"]
    decoded = (info.get("decoded_width", w), info.get("decoded_height", h))
    if (src.width, src.height) != decoded:
        return None, f"the source {path} is {src.width}x{src.height}, the build's was {w}x{h}"
    if decoded != (w, h):
        src.read_at((w, h))  # the build read its frames shrunk (BuildConfig.frame_max_side)
    return (lambda i: src.read_frame(i).image), None


def write_report(
    bundle_dir: str | os.PathLike,
    config: ReportConfig = ReportConfig(),
    frames: Callable[[int], np.ndarray] | None = None,
    *,
    manifest: dict | None = None,
    frames_note: str | None = None,
    refresh: bool = False,
) -> Path:
    """Write ``bundle_dir/report.html`` (atomically) and its thumbnails in ``report/``.

    Parameters
    ----------
    bundle_dir : str or Path
        The bundle folder (during a build: the writer's temporary folder).
    config : ReportConfig
    frames : callable(index) -> ndarray (H, W, 3) uint8 BGR, optional
        Reads input frame ``index``. Without it, thumbnails already in ``report/`` are
        used and the other chosen pairs are listed without images.
    manifest : dict, optional
        The manifest (default: ``bundle_dir/manifest.json`` as stored).
    frames_note : str, optional
        Why ``frames`` is None, shown when an image is missing.
    refresh : bool
        Make the thumbnails again even when ``report/`` has them.

    Returns
    -------
    Path
        The page written.
    """
    from dmpano.report.figures import (
        Thumbnails,
        frame_outlines,
        motion_plot_svg,
        output_thumbnails,
    )
    from dmpano.report.page import render

    root = Path(bundle_dir)
    if manifest is None:
        manifest = json.loads((root / "manifest.json").read_text(encoding="utf-8"))
    data = report_data(manifest, config)
    thumbs = Thumbnails(root, frames, refresh=refresh)
    figs = {c["position"]: thumbs.pair(manifest, c["position"], config) for c in data["chosen"]}
    closure = thumbs.closure(manifest, config)
    thumbs.save_index()
    missing = [f for f in [*figs.values(), closure] if f is not None and "missing" in f]
    note = None
    if missing:
        why = frames_note or missing[0]["missing"]
        note = (
            f"{len(missing)} of the chosen pairs have no images: {why}. "
            "Rebuild, or run `dmpano report BUNDLE --source VIDEO` with the input."
        )
    data["frames_available"] = not missing
    data["panorama_marks"] = frame_outlines(root, manifest, data["chosen"])
    page = render(
        root,
        manifest,
        data,
        motion_plot_svg(data),
        figs,
        closure,
        output_thumbnails(root, manifest, config, data["panorama_marks"]),
        note,
    )
    return atomic_write_text(root / REPORT_NAME, page)
