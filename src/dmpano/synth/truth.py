"""Ground truth of a synthetic sweep: the in-memory :class:`Truth` and ``truth.json``.

``truth.json`` layout (``format`` ``"dmpano-synth-truth"``, ``version`` 1)::

    {
      "format": "dmpano-synth-truth", "version": 1,
      "panorama": "examplepano.jpg",
      "config": {... every SweepConfig field ...},
      "width": 384, "height": 288, "fps": 30.0, "n_frames": 251,
      "conventions": "...one-line reminder...",
      "frames": [
        {"index": 0, "yaw_deg": ..., "pitch_deg": ..., "roll_deg": ..., "focal_px": ...,
         "gain": ..., "R": 3x3 world -> camera, "K": 3x3,
         "to_prev": 3x3 pixel homography frame t -> t-1 (identity for frame 0),
         "sprite_ids_visible": [1, 3]},
        ...
      ],
      "zoom_segments": [{"at_fraction": 0.5, "first": f, "last": l, "peak_scale": k,
                         "hold": [h0, h1]}],
      "sprites": [{"id": 1, "kind": "walker", "yaw0_deg": ..., ...}],
      "frames_dir": "frames/" or null, "masks": "masks/" or null,
      "sprite_ids": "sprite_ids/" or null,
      "video": {"file": "sweep.mp4", "fourcc": "FFV1" | "mp4v" | "avc1", "frames": N,
                "psnr_db": mean, "min_psnr_db": worst, "lossless": bool,
                H.264 only: "encoder": "libx264", "pix_fmt": "yuv420p",
                "bitrate": bit/s or null, "crf": 23 or null} or null,
      "cylinder": {"image": "cylinder.png", "width": W, "height": H, "focal_px": f,
                   "horizon_row": r, "yaw0_deg": y0}
    }

Yaw is unwrapped: it changes continuously from the start yaw over the whole sweep,
growing for a rightward pan and decreasing for a leftward one (``config.pan_direction``
-1); :func:`yaw_progress_deg` gives the pan swept in the pan's own direction.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dmpano.errors import InputError, check_param
from dmpano.synth.camera import relative_homography
from dmpano.synth.sprites import SpriteSpec

FORMAT = "dmpano-synth-truth"
VERSION = 1

CONVENTIONS = (
    "pixel (x, y) with origin at the centre of the top-left pixel; R = Rz(roll) Rx(pitch) "
    "Ry(yaw) world->camera, world x right y down z forward; to_prev maps frame t pixels to "
    "frame t-1 pixels"
)


@dataclass(frozen=True)
class ZoomSegment:
    """A stop-and-zoom episode: the pan halts, focal ramps to ``peak_scale * f`` and back.

    Attributes
    ----------
    at_fraction : float
        Where in the pan the stop happens (fraction of the pan steps).
    first, last : int
        First and last frame of the episode (both at the base focal length; the yaw is
        constant from ``first`` to ``last``).
    peak_scale : float
    hold : tuple of 2 int
        First and last frame (inclusive) held at the peak focal length.
    """

    at_fraction: float
    first: int
    last: int
    peak_scale: float
    hold: tuple[int, int]

    def to_dict(self) -> dict:
        return {
            "at_fraction": self.at_fraction,
            "first": self.first,
            "last": self.last,
            "peak_scale": self.peak_scale,
            "hold": list(self.hold),
        }


@dataclass(frozen=True)
class CylinderInfo:
    """Geometry of the true cylindrical panorama (see :mod:`dmpano.synth.cylinder`).

    Column ``x`` (pixel centre) looks at yaw ``yaw0 + 2 pi x / width``; row ``y`` is at
    height ``(y - horizon_row) / focal_px`` on the cylinder of radius 1 (y down).
    """

    width: int
    height: int
    focal_px: float
    horizon_row: float
    yaw0_deg: float
    image: str | None = None

    def to_dict(self) -> dict:
        return {
            "image": self.image,
            "width": self.width,
            "height": self.height,
            "focal_px": self.focal_px,
            "horizon_row": self.horizon_row,
            "yaw0_deg": self.yaw0_deg,
        }


@dataclass(frozen=True, eq=False)
class Truth:
    """Everything known about a synthetic sweep.

    Arrays are float64 with one entry per frame (``N = n_frames``).

    Attributes
    ----------
    config : SweepConfig
    panorama : str
        Name of the source panorama.
    width, height : int
        Frame size in pixels.
    fps : float
    yaw_deg, pitch_deg, roll_deg : ndarray, shape (N,)
        Camera angles (yaw unwrapped, continuous over the sweep).
    focal : ndarray, shape (N,)
        Focal length in pixels.
    gain : ndarray, shape (N,)
        Exposure gain applied before noise.
    R : ndarray, shape (N, 3, 3)
        World -> camera rotations.
    K : ndarray, shape (N, 3, 3)
        Intrinsics.
    to_prev : ndarray, shape (N, 3, 3)
        ``to_prev[t]`` maps pixels of frame t to frame t-1 (identity for t = 0),
        ``H[2, 2] == 1``.
    zoom_segments : tuple of ZoomSegment
    sprites : tuple of SpriteSpec
    sprite_ids_visible : tuple of tuple of int
        Per frame, the ids with at least one mask pixel (empty tuples before rendering).
    cylinder : CylinderInfo or None
    root : Path or None
        Folder the sweep was loaded from (None for an in-memory plan).
    video : dict or None
        ``{"file", "fourcc", "frames", "psnr_db", "min_psnr_db", "lossless"}`` of the
        written video (the last four only when it was verified).
    """

    config: object
    panorama: str
    width: int
    height: int
    fps: float
    yaw_deg: np.ndarray
    pitch_deg: np.ndarray
    roll_deg: np.ndarray
    focal: np.ndarray
    gain: np.ndarray
    R: np.ndarray
    K: np.ndarray
    to_prev: np.ndarray
    zoom_segments: tuple[ZoomSegment, ...] = ()
    sprites: tuple[SpriteSpec, ...] = ()
    sprite_ids_visible: tuple[tuple[int, ...], ...] = ()
    cylinder: CylinderInfo | None = None
    root: Path | None = None
    video: dict | None = None

    @property
    def n_frames(self) -> int:
        return len(self.focal)

    @property
    def pan_direction(self) -> int:
        """1 for a rightward pan (yaw grows), -1 for a leftward one (from the config)."""
        return int(getattr(self.config, "pan_direction", 1))

    def frame_path(self, t: int) -> Path:
        """``root/frames/NNNNN.png`` of frame ``t``."""
        return self._root() / "frames" / f"{t:05d}.png"

    def mask_path(self, t: int) -> Path:
        """``root/masks/NNNNN.png`` (union of sprites, 0/255) of frame ``t``."""
        return self._root() / "masks" / f"{t:05d}.png"

    def sprite_ids_path(self, t: int) -> Path:
        """``root/sprite_ids/NNNNN.png`` (0 background, else the sprite id) of frame ``t``."""
        return self._root() / "sprite_ids" / f"{t:05d}.png"

    def cylinder_path(self) -> Path:
        check_param(
            self.cylinder is not None and self.cylinder.image is not None,
            "truth.cylinder",
            "a sweep written with its cylinder image",
            None,
        )
        return self._root() / str(self.cylinder.image)

    def _root(self) -> Path:
        check_param(self.root is not None, "truth.root", "a sweep loaded from disk", None)
        return Path(self.root)

    # -------------------------------------------------------------- serialisation

    def to_json_dict(self, with_frames: bool = True) -> dict:
        """The ``truth.json`` document (see the module docstring); ``with_frames``: whether the
        sweep's PNG frames were written (``"frames_dir"`` null when not)."""
        n = self.n_frames
        vis = self.sprite_ids_visible or tuple(() for _ in range(n))
        frames = []
        for t in range(n):
            frames.append(
                {
                    "index": t,
                    "yaw_deg": float(self.yaw_deg[t]),
                    "pitch_deg": float(self.pitch_deg[t]),
                    "roll_deg": float(self.roll_deg[t]),
                    "focal_px": float(self.focal[t]),
                    "gain": float(self.gain[t]),
                    "R": self.R[t].tolist(),
                    "K": self.K[t].tolist(),
                    "to_prev": self.to_prev[t].tolist(),
                    "sprite_ids_visible": [int(i) for i in vis[t]],
                }
            )
        has_sprites = len(self.sprites) > 0
        return {
            "format": FORMAT,
            "version": VERSION,
            "panorama": self.panorama,
            "config": self.config.to_dict(),
            "width": self.width,
            "height": self.height,
            "fps": self.fps,
            "n_frames": n,
            "conventions": CONVENTIONS,
            "frames": frames,
            "zoom_segments": [z.to_dict() for z in self.zoom_segments],
            "sprites": [s.to_dict() for s in self.sprites],
            "frames_dir": "frames/" if with_frames else None,
            "masks": "masks/" if has_sprites else None,
            "sprite_ids": "sprite_ids/" if has_sprites else None,
            "video": self.video,
            "cylinder": None if self.cylinder is None else self.cylinder.to_dict(),
        }

    @classmethod
    def from_json_dict(cls, doc: dict, root: Path | None = None) -> Truth:
        """Parse a ``truth.json`` document (raises :class:`InputError` when malformed)."""
        from dmpano.synth.sweep import SweepConfig

        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise InputError(f"not a dmpano synthetic-sweep truth file (format {FORMAT!r})")
        if doc.get("version") != VERSION:
            raise InputError(
                f"truth.json version {doc.get('version')!r} is not supported (expected {VERSION})"
            )
        try:
            frames = doc["frames"]

            def col(key: str) -> np.ndarray:
                return np.array([f[key] for f in frames], dtype=np.float64)

            def mats(key: str) -> np.ndarray:
                return np.array([f[key] for f in frames], dtype=np.float64).reshape(-1, 3, 3)

            cyl = doc.get("cylinder")
            return cls(
                config=SweepConfig.from_dict(doc["config"]),
                panorama=str(doc["panorama"]),
                width=int(doc["width"]),
                height=int(doc["height"]),
                fps=float(doc["fps"]),
                yaw_deg=col("yaw_deg"),
                pitch_deg=col("pitch_deg"),
                roll_deg=col("roll_deg"),
                focal=col("focal_px"),
                gain=col("gain"),
                R=mats("R"),
                K=mats("K"),
                to_prev=mats("to_prev"),
                zoom_segments=tuple(
                    ZoomSegment(
                        at_fraction=float(z["at_fraction"]),
                        first=int(z["first"]),
                        last=int(z["last"]),
                        peak_scale=float(z["peak_scale"]),
                        hold=(int(z["hold"][0]), int(z["hold"][1])),
                    )
                    for z in doc["zoom_segments"]
                ),
                sprites=tuple(
                    SpriteSpec(
                        **{
                            **s,
                            "colour_a": tuple(s["colour_a"]),
                            "colour_b": tuple(s["colour_b"]),
                        }
                    )
                    for s in doc["sprites"]
                ),
                sprite_ids_visible=tuple(
                    tuple(int(i) for i in f["sprite_ids_visible"]) for f in frames
                ),
                cylinder=None
                if cyl is None
                else CylinderInfo(
                    width=int(cyl["width"]),
                    height=int(cyl["height"]),
                    focal_px=float(cyl["focal_px"]),
                    horizon_row=float(cyl["horizon_row"]),
                    yaw0_deg=float(cyl["yaw0_deg"]),
                    image=cyl.get("image"),
                ),
                root=root,
                video=doc.get("video"),
            )
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise InputError(f"truth.json is malformed: {type(exc).__name__}: {exc}") from exc


def load_truth(path: str | Path) -> Truth:
    """Read the ground truth of a sweep written by :func:`dmpano.synth.write_sweep`.

    Parameters
    ----------
    path : str or Path
        The sweep folder, or its ``truth.json``.

    Raises
    ------
    InputError
        Missing, unreadable or malformed truth.
    """
    p = Path(path)
    file = p / "truth.json" if p.is_dir() else p
    if not file.is_file():
        raise InputError(f"{str(file)!r} not found: expected a folder written by `dmpano synth`")
    try:
        doc = json.loads(file.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{str(file)!r} is not readable JSON: {exc}") from exc
    return Truth.from_json_dict(doc, root=file.parent)


def _check_index(truth: Truth, t: int, name: str = "t") -> int:
    check_param(
        isinstance(t, int | np.integer) and 0 <= int(t) < truth.n_frames,
        name,
        f"a frame index in [0, {truth.n_frames - 1}]",
        t,
    )
    return int(t)


def true_to_prev(truth: Truth, t: int) -> np.ndarray:
    """True pixel homography frame ``t`` -> frame ``t - 1`` (identity for ``t = 0``).

    Returns
    -------
    ndarray, shape (3, 3), float64, ``H[2, 2] == 1``
    """
    return truth.to_prev[_check_index(truth, t)].copy()


def true_homography(truth: Truth, src: int, dst: int) -> np.ndarray:
    """True pixel homography from frame ``src`` to frame ``dst`` (any two frames).

    ``K_dst R_dst R_src^T K_src^-1``; equals the product of ``to_prev`` from ``src`` down
    to ``dst + 1`` when ``dst < src``.

    Returns
    -------
    ndarray, shape (3, 3), float64, ``H[2, 2] == 1``
    """
    s = _check_index(truth, src, "src")
    d = _check_index(truth, dst, "dst")
    return relative_homography(truth.K[s], truth.R[s], truth.K[d], truth.R[d])


def yaw_progress_deg(truth: Truth) -> np.ndarray:
    """Yaw swept since frame 0 in the pan's direction, shape (N,), degrees (0 at frame 0).

    ``yaw - yaw[0]`` for a rightward pan, ``yaw[0] - yaw`` for a leftward one, so it
    grows in both.
    """
    return truth.pan_direction * (truth.yaw_deg - truth.yaw_deg[0])


def frame_of_closure(truth: Truth) -> int | None:
    """First frame at least 360 degrees of pan past frame 0 (either direction), or None."""
    idx = np.nonzero(yaw_progress_deg(truth) >= 360.0 - 1e-9)[0]
    return int(idx[0]) if len(idx) else None


def angular_overlap_deg(truth: Truth) -> float:
    """Yaw swept beyond a full turn (negative when the sweep does not close)."""
    return float(yaw_progress_deg(truth)[-1] - 360.0)
