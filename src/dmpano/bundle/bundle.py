"""Reading a bundle folder: :class:`Bundle`.

Coordinate systems (all pixel coordinates ``(x, y)``, origin at the centre of the
top-left pixel, x right, y down; see :mod:`dmpano.geometry`):

* frame pixels of frame ``t`` (``t`` is the position in ``manifest["frames"]``);
* conic-mosaic coordinates: frame-0 pixels, extended (eq. 20); ``to_mosaic`` of frame
  ``t`` maps its pixels there. The image ``mosaic_conic.jpg`` shows them shifted: its
  pixel ``(i, j)`` is mosaic coordinate ``(origin_x + i, origin_y + j)``;
* panorama pixels ``(l, r)``: of the 360° cylinder (``ConeGeometry.mosaic_to_panorama``)
  when the bundle has a cone; for a *partial* panorama (no cone: the sweep did not close)
  the panorama image IS the conic-mosaic image, so panorama pixels are mosaic coordinates
  minus the mosaic origin.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from dmpano.errors import BundleError, DmpanoError, check_param
from dmpano.geometry import apply_homography
from dmpano.io.atomic import is_incomplete
from dmpano.mosaic.cone import ConeGeometry

from .manifest import _ADVICE, MANIFEST_NAME, validate_manifest
from .writer import check_referenced_files


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not valid JSON")


class Bundle:
    """A validated bundle folder (see ``docs/bundle.md``). Create it with :meth:`open`.

    Attributes
    ----------
    path : pathlib.Path
        The bundle folder.
    manifest : dict
        The parsed ``manifest.json`` (treat it as read-only).
    """

    def __init__(self, path: Path, manifest: dict) -> None:
        self._path = path
        self._manifest = manifest
        self._cone: ConeGeometry | None = None
        self._images: dict[str, np.ndarray] = {}
        self._to_mosaic: dict[int, np.ndarray] = {}
        self._positions: dict[int, int] | None = None
        cone = manifest["panorama"]["cone"]
        if cone is not None:
            self._cone = ConeGeometry.from_dict(cone)

    # ---- opening -------------------------------------------------------------------
    @classmethod
    def open(cls, path: str | os.PathLike) -> Bundle:
        """Open and validate a bundle folder.

        Checks that the folder exists, that ``manifest.json`` exists and parses, that its
        format and version are this dmpano's, that it passes the schema and the
        cross-field rules, and that the images it names exist. Images are not decoded
        until asked for.

        Parameters
        ----------
        path : str or os.PathLike
            The bundle folder (or its ``manifest.json``).

        Returns
        -------
        Bundle

        Raises
        ------
        BundleError
            One line naming the problem and the fix.
        """
        check_param(isinstance(path, str | os.PathLike), "path", "a str or os.PathLike", path)
        root = Path(path)
        if root.name == MANIFEST_NAME and root.is_file():
            root = root.parent
        if not root.exists():
            raise BundleError(
                f"{root} does not exist; check the path, or create it with `dmpano build`"
            )
        if not root.is_dir():
            raise BundleError(
                f"{root} is not a folder; pass a bundle folder made by `dmpano build`"
            )
        if is_incomplete(root):
            raise BundleError(
                f"{root} is the unfinished output of a build that was stopped, not a bundle; "
                "delete it and run `dmpano build` again"
            )
        file = root / MANIFEST_NAME
        if not file.is_file():
            raise BundleError(
                f"{root} has no {MANIFEST_NAME}: it is not a dmpano bundle (or its build was "
                "interrupted); rebuild it with `dmpano build`"
            )
        try:
            text = file.read_text(encoding="utf-8")
        except UnicodeDecodeError as exc:
            raise BundleError(f"{file} is not UTF-8 text; {_ADVICE}") from exc
        except OSError as exc:
            raise BundleError(
                f"cannot read {file}: {exc.strerror or exc}; check its permissions"
            ) from exc
        try:
            doc = json.loads(text, parse_constant=_reject_constant)
        except json.JSONDecodeError as exc:
            raise BundleError(
                f"{file} is not valid JSON ({exc.msg} at line {exc.lineno} column "
                f"{exc.colno}); {_ADVICE}"
            ) from exc
        except ValueError as exc:
            raise BundleError(f"{file} is not valid JSON ({exc}); {_ADVICE}") from exc
        except RecursionError as exc:
            raise BundleError(f"{file} is nested too deeply to be a manifest; {_ADVICE}") from exc
        validate_manifest(doc, where=str(file))
        missing = check_referenced_files(root, doc)
        if missing is not None:
            raise BundleError(f"{file}: {missing}; {_ADVICE}")
        return cls(root, doc)

    # ---- properties ----------------------------------------------------------------
    @property
    def path(self) -> Path:
        """The bundle folder."""
        return self._path

    @property
    def manifest(self) -> dict:
        """The parsed, validated ``manifest.json``."""
        return self._manifest

    @property
    def frames(self) -> int:
        """Number of frames (entries of ``manifest["frames"]``)."""
        return len(self._manifest["frames"])

    @property
    def cone(self) -> ConeGeometry | None:
        """The conic-mosaic <-> cylinder geometry, or None for a partial panorama."""
        return self._cone

    @property
    def wraps(self) -> bool:
        """Whether the panorama is a closed 360° cylinder."""
        return bool(self._manifest["panorama"]["wraps"])

    def frame(self, t: int) -> dict:
        """The manifest entry of frame ``t`` (position in the sequence, not input index)."""
        return self._manifest["frames"][self._check_t(t)]

    def position(self, index: int) -> int:
        """Position ``t`` in ``manifest["frames"]`` of input frame ``index``.

        Manifest fields refer to frames by input index (``frames[t]["index"]``,
        ``panorama.closure.frame``); the coordinate methods take positions.

        Raises
        ------
        ParameterError
            No frame has this index.
        """
        if self._positions is None:
            self._positions = {fr["index"]: t for t, fr in enumerate(self._manifest["frames"])}
        check_param(
            isinstance(index, int | np.integer) and index in self._positions,
            "index",
            "the input index of a frame of the bundle",
            index,
        )
        return self._positions[int(index)]

    # ---- images --------------------------------------------------------------------
    def _image(self, name: str, width: int, height: int) -> np.ndarray:
        if name not in self._images:
            from dmpano.io.image import imread

            file = self._path / name
            try:
                img = imread(file)
            except DmpanoError as exc:
                raise BundleError(f"{exc}; {_ADVICE}") from exc
            if img.shape[:2] != (height, width):
                raise BundleError(
                    f"{file} is {img.shape[1]}x{img.shape[0]} but the manifest says "
                    f"{width}x{height}; {_ADVICE}"
                )
            self._images[name] = img
        return self._images[name]

    def panorama_image(self) -> np.ndarray:
        """The panorama (``panorama.image``), decoded on first use and cached.

        For a 360° bundle this is the cylinder; for a partial one it is the conic mosaic
        (the same picture as :meth:`mosaic_image`).

        Returns
        -------
        ndarray, shape (height, width, 3), uint8, BGR

        Raises
        ------
        BundleError
            The file cannot be decoded or its size is not the manifest's.
        """
        p = self._manifest["panorama"]
        return self._image(p["image"], p["width"], p["height"])

    def mosaic_image(self) -> np.ndarray:
        """The conic mosaic (``panorama.mosaic.image``), decoded on first use and cached.

        Returns
        -------
        ndarray, shape (mosaic height, mosaic width, 3), uint8, BGR
        """
        m = self._manifest["panorama"]["mosaic"]
        return self._image(m["image"], m["width"], m["height"])

    # ---- coordinates ---------------------------------------------------------------
    def _check_t(self, t: object) -> int:
        check_param(
            isinstance(t, int | np.integer) and not isinstance(t, bool) and 0 <= t < self.frames,
            "t",
            f"a frame position in [0, {self.frames - 1}]",
            t,
        )
        return int(t)

    def to_mosaic(self, t: int) -> np.ndarray:
        """Matrix of frame ``t`` -> conic mosaic (``P_t`` of eq. 19/20).

        Returns
        -------
        ndarray, shape (3, 3), float64
            Maps homogeneous frame pixels ``(x, y, 1)`` to mosaic coordinates.

        Raises
        ------
        ParameterError
            ``t`` is out of range, or the frame was not placed in the mosaic
            (``to_mosaic`` is null).
        """
        t = self._check_t(t)
        if t not in self._to_mosaic:
            m = self._manifest["frames"][t]["to_mosaic"]
            check_param(m is not None, "t", "a frame placed in the mosaic (to_mosaic not null)", t)
            self._to_mosaic[t] = np.asarray(m, dtype=np.float64)
        return self._to_mosaic[t]

    @staticmethod
    def _points(a: object, name: str) -> np.ndarray:
        arr = np.asarray(a, dtype=np.float64)
        if arr.shape == (2,):
            arr = arr[None, :]
        check_param(
            arr.ndim == 2 and arr.shape[1] == 2, name, "points of shape (N, 2) or (2,)", arr.shape
        )
        return arr

    def _origin(self) -> np.ndarray:
        return np.asarray(self._manifest["panorama"]["mosaic"]["origin"], dtype=np.float64)

    def _rotation_model(self, t: int):
        """(RotationModel of frame t alone, CylinderProjection) when the panorama is reached
        through camera rotations (``panorama.projection.kind == "rotations"``), else None."""
        from dmpano.mosaic.rotations import CylinderProjection, RotationModel

        proj = self._manifest["panorama"].get("projection") or {}
        if proj.get("kind") != "rotations":
            return None
        src = self._manifest["source"]
        frame = self._manifest["frames"][t]
        rot = np.asarray(frame["rotation"], dtype=np.float64)
        model = RotationModel(
            v=rot[None],
            # a frame of a zoom (§5) is its camera at base scale, magnified
            focal=float(proj["focal_px"]) * float(frame.get("zoom_scale", 1.0)),
            width=int(src["width"]),
            height=int(src["height"]),
        )
        cyl = CylinderProjection(
            focal=float(proj["focal_px"]),
            width=int(self._manifest["panorama"]["width"]),
            height=int(self._manifest["panorama"]["height"]),
            horizon=float(proj["horizon_row"]),
            yaw0=float(proj["yaw0_rad"]),
            wraps=bool(proj["wraps"]),
        )
        return model, cyl

    def frame_to_panorama(self, t: int, xy: np.ndarray) -> np.ndarray:
        """Frame-``t`` pixels -> panorama pixels.

        With a cone: ``ConeGeometry.mosaic_to_panorama(to_mosaic(t) @ xy)``, and when the
        panorama wraps, ``l`` is wrapped into ``[-0.5, width - 0.5)`` (so ``round(l)`` is a
        column of the image). Without a cone (partial panorama, whose image is the conic
        mosaic image): ``to_mosaic(t) @ xy - origin``.

        Parameters
        ----------
        t : int
            Frame position in ``manifest["frames"]``.
        xy : array_like, shape (N, 2) or (2,)
            Frame pixels ``(x, y)``.

        Returns
        -------
        ndarray, shape (N, 2), float64
            Panorama pixels ``(l, r)`` (l right, r down).
        """
        pts = self._points(xy, "xy")
        rot = self._rotation_model(t)
        if rot is not None:
            model, proj = rot
            return proj.to_panorama(model.frame_to_dirs(0, pts))
        mos = apply_homography(self.to_mosaic(t), pts)
        cone = self._cone
        if cone is None:
            return mos - self._origin()
        lr = cone.mosaic_to_panorama(mos)
        if self.wraps:
            lr[:, 0] = np.mod(lr[:, 0] + 0.5, cone.width) - 0.5
        return lr

    def panorama_to_frame(self, t: int, lr: np.ndarray) -> np.ndarray:
        """Panorama pixels -> frame-``t`` pixels (the inverse of :meth:`frame_to_panorama`).

        On a wrapping panorama a column is seen at ``l``, ``l + width`` (one turn later)
        and ``l - width`` of the unrolled cone; for each point the copy whose frame-``t``
        position is nearest the frame's centre is returned, i.e. the one frame ``t`` can
        actually see.

        Parameters
        ----------
        t : int
            Frame position in ``manifest["frames"]``.
        lr : array_like, shape (N, 2) or (2,)
            Panorama pixels ``(l, r)``.

        Returns
        -------
        ndarray, shape (N, 2), float64
            Frame pixels ``(x, y)``; may lie outside the frame.
        """
        pts = self._points(lr, "lr")
        rot = self._rotation_model(t)
        if rot is not None:
            model, proj = rot
            xy, _ = model.dirs_to_frame(0, proj.dirs(pts))
            return xy
        inv = np.linalg.inv(self.to_mosaic(t))
        cone = self._cone
        if cone is None:
            return apply_homography(inv, pts + self._origin())
        shifts = (0.0, -1.0, 1.0) if self.wraps else (0.0,)
        src = self._manifest["source"]
        centre = np.array([(src["width"] - 1) / 2.0, (src["height"] - 1) / 2.0])
        best = best_d = None
        for k in shifts:
            cand = pts.copy()
            cand[:, 0] += k * cone.width
            xy = apply_homography(inv, cone.panorama_to_mosaic(cand))
            d = np.hypot(*(xy - centre).T)
            if best is None:
                best, best_d = xy, d
            else:
                better = d < best_d
                best[better], best_d[better] = xy[better], d[better]
        return best

    def __repr__(self) -> str:
        p = self._manifest["panorama"]
        kind = "360°" if p["wraps"] else f"partial {p['span_deg']:.0f}°"
        return (
            f"Bundle({str(self._path)!r}, {self.frames} frames, {kind} {p['width']}x{p['height']})"
        )
