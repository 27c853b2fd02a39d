"""Synthetic ground-truth hand-held 360° sweeps rendered from an equirectangular panorama.

Public API
----------
bundled_panorama() -> Path : the bundled demo panorama (Pannellum, CC BY-SA 3.0).
SweepConfig : every parameter of a sweep (frozen dataclass, validated).
plan_sweep(config) -> Truth : the exact camera path, no rendering.
hard_family(n, seed0) -> list[SweepConfig] : seeded drifting hand-held 360° sweeps (both
    directions, 0.5-4.5°/frame steps, 14-15° tilt and 8-9° roll drift), to be rendered
    from ``HARD_PANORAMAS[i % 3]``.
render_sweep(panorama, config) -> Sweep : lazily rendered frames (``SweepFrame``).
write_sweep(panorama, out_dir, config, force=False, video="ffv1", bitrate=None) -> Truth :
    a sweep folder (frames/, masks/, sprite_ids/, sweep.mp4 as FFV1, mp4v or H.264,
    cylinder.png, truth.json), written atomically.
load_truth(dir) -> Truth ; true_to_prev(truth, t) ; true_homography(truth, src, dst).
render_cylinder(panorama, focal_px, height_px, horizon_row, width, yaw0_deg) -> image ;
    cylinder_geometry(truth) ; true_cylinder_coords(truth, t, xy).
Equirect, rotation_matrix, intrinsics, relative_homography, pixel_rays, project_rays :
    the exact pinhole-in-a-panorama camera (``dmpano.synth.camera``).

Conventions: see :mod:`dmpano.synth.camera` (world x right, y down, z forward;
``R = Rz(roll) Rx(pitch) Ry(yaw)`` world -> camera; yaw > 0 pans right, pitch > 0 looks
up, roll > 0 turns the image content clockwise) and :mod:`dmpano.geometry` (pixels).
"""

from __future__ import annotations

import shutil
import tempfile
from importlib.resources import files
from pathlib import Path

from dmpano.synth.camera import (
    Equirect,
    intrinsics,
    load_panorama,
    pixel_rays,
    project_rays,
    relative_homography,
    rotation_angles,
    rotation_matrix,
)
from dmpano.synth.cylinder import (
    cylinder_geometry,
    cylinder_width,
    render_cylinder,
    true_cylinder_coords,
)
from dmpano.synth.sprites import SpriteSpec
from dmpano.synth.sweep import (
    HARD_PANORAMAS,
    MAX_ZOOM_STEP,
    Sweep,
    SweepConfig,
    SweepFrame,
    hard_family,
    parse_bitrate,
    plan_sweep,
    psnr,
    render_sweep,
    video_psnr,
    write_sweep,
)
from dmpano.synth.truth import (
    CylinderInfo,
    Truth,
    ZoomSegment,
    load_truth,
    true_homography,
    true_to_prev,
)

BUNDLED_NAME = "examplepano.jpg"


def bundled_panorama() -> Path:
    """Path of the bundled 4096 x 2048 demo panorama (Pannellum's example, CC BY-SA 3.0).

    Returns
    -------
    Path
        A real file (extracted to the temporary folder if the package is zipped).
    """
    res = files("dmpano").joinpath("data", BUNDLED_NAME)
    if isinstance(res, Path):
        return res
    dest = Path(tempfile.gettempdir()) / f"dmpano-{BUNDLED_NAME}"
    if not dest.is_file():
        with res.open("rb") as src, open(dest, "wb") as dst:
            shutil.copyfileobj(src, dst)
    return dest


__all__ = [
    "BUNDLED_NAME",
    "HARD_PANORAMAS",
    "MAX_ZOOM_STEP",
    "CylinderInfo",
    "Equirect",
    "SpriteSpec",
    "Sweep",
    "SweepConfig",
    "SweepFrame",
    "Truth",
    "ZoomSegment",
    "bundled_panorama",
    "cylinder_geometry",
    "cylinder_width",
    "hard_family",
    "intrinsics",
    "load_panorama",
    "load_truth",
    "parse_bitrate",
    "pixel_rays",
    "plan_sweep",
    "project_rays",
    "psnr",
    "relative_homography",
    "render_cylinder",
    "render_sweep",
    "rotation_angles",
    "rotation_matrix",
    "true_cylinder_coords",
    "true_homography",
    "true_to_prev",
    "video_psnr",
    "write_sweep",
]
