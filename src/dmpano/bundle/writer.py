"""Writing a bundle folder all-or-nothing.

:class:`BundleWriter` fills a hidden temporary folder next to the destination and renames
it into place only after the manifest validated, so a reader (or a crashed run) never
sees a folder that looks like a complete bundle but is not.
"""

from __future__ import annotations

import contextlib
import copy
import json
import math
import os
import shutil
from collections.abc import Iterable
from pathlib import Path, PurePosixPath
from types import TracebackType

import cv2
import numpy as np

from dmpano.errors import BundleError, DmpanoError, OutputError, ParameterError, check_param
from dmpano.io.atomic import (
    atomic_write_text,
    check_apart,
    check_replaceable,
    created_parents,
    make_incomplete_folder,
    mark_complete,
    remove_empty_folders,
    remove_stale_folders,
    temporary_folder,
    write_fix,
)
from dmpano.io.image import imwrite

from .jsonfile import dumps_lines
from .manifest import FORMAT, MANIFEST_NAME, json_path, manifest_problem

#: numpy's values that stand for JSON ones (see :func:`_plain`)
_NUMPY = np.ndarray | np.bool_ | np.integer | np.floating


def _plain(obj: object) -> object:
    """``json.dumps``'s ``default``: numpy's arrays and scalars as plain JSON values."""
    if not isinstance(obj, _NUMPY):
        raise TypeError(f"{type(obj).__name__} is not JSON")
    return obj.tolist() if isinstance(obj, np.ndarray) else obj.item()


def to_json_ready(obj: object, where: tuple = ()) -> object:
    """A copy of ``obj`` made of plain JSON types (numpy scalars and arrays converted).

    Parameters
    ----------
    obj : object
        dicts (str keys), lists, tuples, numpy arrays, str, bool, int, float, numpy
        scalars, None.

    Raises
    ------
    ParameterError
        A NaN or infinite number, a non-str key or an unsupported type, naming its JSON
        path.
    """
    if isinstance(obj, _NUMPY):
        obj = _plain(obj)
    if obj is None or isinstance(obj, bool | str):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        if not math.isfinite(obj):
            raise ParameterError(
                f"obj: {json_path(where)} is {float(obj)}; JSON has no NaN or infinity, "
                "store null or a finite number"
            )
        return float(obj)
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            check_param(isinstance(k, str), f"obj: {json_path(where)}", "str keys", k)
            out[k] = to_json_ready(v, (*where, k))
        return out
    if isinstance(obj, list | tuple):
        return [to_json_ready(v, (*where, i)) for i, v in enumerate(obj)]
    raise ParameterError(
        f"obj: {json_path(where)} is a {type(obj).__name__}, which JSON cannot hold; "
        "convert it to dict, list, str, number, bool or None"
    )


def _inner_path(root: Path, name: object) -> Path:
    check_param(isinstance(name, str | os.PathLike), "name", "a file name inside the bundle", name)
    rel = PurePosixPath(Path(name).as_posix())
    check_param(
        bool(rel.parts) and not rel.is_absolute() and ".." not in rel.parts,
        "name",
        "a relative file name inside the bundle (no absolute path, no '..')",
        str(name),
    )
    return root.joinpath(*rel.parts)


def is_bundle_folder(folder: Path) -> bool:
    """Whether ``folder`` holds a ``manifest.json`` of format ``dmpano-bundle`` (cheap: the
    rest of the manifest is not checked, so an old or damaged bundle still counts)."""
    try:
        doc = json.loads((Path(folder) / MANIFEST_NAME).read_bytes())
    except (OSError, ValueError, RecursionError):
        return False
    return isinstance(doc, dict) and doc.get("format") == FORMAT


def check_referenced_files(root: Path, manifest: dict) -> str | None:
    """The first image the manifest names (panorama images, the viewer's tiles, zoom
    levels, object sprites, the dynamic mosaic) that is not a file under ``root``, as
    ``"<json path> names <file>, which does not exist"``; None when all exist."""
    pano = manifest["panorama"]
    refs = [
        (("panorama", "image"), pano["image"]),
        (("panorama", "mosaic", "image"), pano["mosaic"]["image"]),
    ]
    if pano["equirect"] is not None:
        refs.append((("panorama", "equirect", "image"), pano["equirect"]["image"]))
    tiles = pano.get("tiles")
    if tiles:  # the viewer fetches each tile inside a level's ranges (see multires.tiles)
        folder = tiles["base_url"]
        refs.append((("panorama", "tiles", "base", "image"), f"{folder}/{tiles['base']['image']}"))
        for k, level in enumerate(tiles["levels"]):
            for row in range(*level["row_range"]):
                for col in range(*level["col_range"]):
                    name = tiles["tile_pattern"].replace("{level}", str(k))
                    name = name.replace("{row}", str(row)).replace("{col}", str(col))
                    refs.append((("panorama", "tiles", "levels", k), f"{folder}/{name}"))
    for i, spot in enumerate(manifest.get("zoom_spots") or []):
        for k, level in enumerate(spot["levels"]):
            refs.append((("zoom_spots", i, "levels", k, "image"), level["image"]))
            if level.get("view"):
                view = level["view"]["image"]
                refs.append((("zoom_spots", i, "levels", k, "view", "image"), view))
    objects = manifest.get("objects") or {}
    if objects.get("dynamic_mosaic") is not None:
        refs.append((("objects", "dynamic_mosaic"), objects["dynamic_mosaic"]))
    for i, track in enumerate(objects.get("tracks", [])):
        for j, entry in enumerate(track["frames"]):
            refs.append((("objects", "tracks", i, "frames", j, "sprite"), entry["sprite"]))
    for where, name in refs:
        if not (root / name).is_file():
            return f"{json_path(where)} names {name}, which does not exist"
    return None


class BundleWriter:
    """Context manager that writes a bundle folder atomically.

    At construction the leftovers of earlier runs on ``out_dir`` that were killed (their
    process is gone) are cleaned up. On entry a temporary sibling folder
    ``.NAME.tmp-<pid>-<hex>`` is created, holding the marker ``.dmpano-incomplete`` until
    just before its rename (so that :meth:`Bundle.open` refuses it: a run killed midway
    never leaves a folder that opens as a bundle); write every file into :attr:`path`
    (with :meth:`write_image`, :meth:`write_json` or any writer). When the ``with``
    body ends without an exception, ``manifest.json`` is read back and validated (schema,
    cross-field rules and that the images it names exist); then the folder is renamed to
    ``out_dir``. An existing ``out_dir`` (allowed only with ``force``, and only when it is
    a bundle or empty) is first renamed away, and removed
    once the new bundle is in place.

    If the body raises (``KeyboardInterrupt`` included), or validation fails, the
    temporary folder and the parent folders created for it are removed and ``out_dir``
    is left as it was.

    Parameters
    ----------
    out_dir : str or os.PathLike
        The bundle folder to create. Missing parent folders are created.
    force : bool
        Replace an existing ``out_dir`` that is a bundle (``manifest.json`` of format
        ``dmpano-bundle``) or empty; any other folder is refused.
    protect : iterable of str or os.PathLike
        Paths that ``out_dir`` may not be, contain or lie inside (the build's input),
        compared resolved.

    Raises
    ------
    OutputError
        (at construction) ``out_dir`` overlaps a ``protect`` path, exists and ``force``
        is false, exists and is not a folder, or is neither a bundle nor empty; (on
        entry) the temporary folder cannot be created; (on exit) the rename fails or
        ``out_dir`` appeared or changed meanwhile.
    BundleError
        (on exit) ``manifest.json`` is missing or invalid, or an image it names is
        missing. Nothing is left on disk.

    Examples
    --------
    >>> with BundleWriter("out/bundle", force=True) as w:  # doctest: +SKIP
    ...     w.write_image("panorama.jpg", pano)
    ...     w.write_json("manifest.json", manifest)
    """

    def __init__(
        self, out_dir: str | os.PathLike, force: bool = False, protect: Iterable = ()
    ) -> None:
        check_param(
            isinstance(out_dir, str | os.PathLike), "out_dir", "a str or os.PathLike", out_dir
        )
        check_param(isinstance(force, bool), "force", "a bool", force)
        out = Path(out_dir)
        self._protect = [Path(p) for p in protect]
        check_apart(out, self._protect)
        check_param(out.name not in ("", ".", ".."), "out_dir", "a folder name", str(out_dir))
        remove_stale_folders(out, "tmp", "old")
        check_replaceable(out, force, is_bundle_folder, "a dmpano bundle")
        self._out = out
        self._force = force
        self._tmp: Path | None = None
        self._made: list[Path] = []  #: parent folders created on entry
        #: bytes of the manifest last written (and validated) by write_json
        #: the manifest's bytes as write_json wrote (and validated) them, and its document
        self._validated: tuple[bytes, dict] | None = None

    # ---- paths ---------------------------------------------------------------------
    @property
    def out_dir(self) -> Path:
        """The final bundle folder."""
        return self._out

    @property
    def path(self) -> Path:
        """The temporary folder to write into (valid inside the ``with`` block)."""
        if self._tmp is None:
            raise OutputError(
                "BundleWriter.path is only valid inside `with BundleWriter(...) as w:`"
            )
        return self._tmp

    # ---- context manager -----------------------------------------------------------
    def __enter__(self) -> BundleWriter:
        if self._tmp is not None:
            raise OutputError("a BundleWriter can be entered once; create a new one")
        parent = self._out.parent
        self._made = created_parents(self._out)
        tmp = temporary_folder(self._out, "tmp")
        try:
            parent.mkdir(parents=True, exist_ok=True)
            make_incomplete_folder(tmp)
        except OSError as exc:
            shutil.rmtree(tmp, ignore_errors=True)
            remove_empty_folders(self._made)
            raise OutputError(
                f"cannot create a folder in {parent}: {exc.strerror or exc}; "
                "check the output path and its permissions"
            ) from exc
        self._tmp = tmp
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> bool:
        tmp = self.path
        try:
            if exc_type is None:
                self._finish(tmp)
        except BaseException as error:
            self._discard(tmp)
            renamed = self._named_as_output(error, tmp)
            if renamed is None:
                raise
            raise renamed from error
        if exc_type is not None:
            self._discard(tmp)
            renamed = self._named_as_output(exc, tmp)
            if renamed is not None:
                raise renamed from exc
        return False

    def _named_as_output(self, error: BaseException | None, tmp: Path) -> DmpanoError | None:
        """``error`` reworded to name the output instead of the hidden temporary folder
        (which is gone by then: a full disk must say ``out/panorama.jpg``), or None when
        it names no file in ``tmp``. An ``OSError`` becomes an :class:`OutputError`."""
        hidden, shown = str(tmp), str(self._out)
        if isinstance(error, DmpanoError) and hidden in str(error):
            # the same class, so that callers (and exit codes) see no difference
            renamed = copy.copy(error)
            renamed.args = (str(error).replace(hidden, shown),)
            return renamed
        if isinstance(error, OSError) and hidden in str(error.filename or ""):
            name = str(error.filename).replace(hidden, shown)
            reason = error.strerror or str(error)
            return OutputError(f"cannot write {name}: {reason}; {write_fix(error)}")
        return None

    def _discard(self, tmp: Path) -> None:
        shutil.rmtree(tmp, ignore_errors=True)
        remove_empty_folders(self._made)

    def _finish(self, tmp: Path) -> None:
        manifest_file = tmp / MANIFEST_NAME
        if not manifest_file.is_file():
            raise BundleError(
                f"refusing to create {self._out}: no {MANIFEST_NAME} was written; "
                "write it with writer.write_json('manifest.json', doc) inside the with block"
            )
        try:
            raw = manifest_file.read_bytes()
            mine = self._validated is not None and raw == self._validated[0]
            doc = self._validated[1] if mine else json.loads(raw.decode("utf-8"))
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise BundleError(
                f"refusing to create {self._out}: {MANIFEST_NAME} is not readable JSON "
                f"({' '.join(str(exc).split())}); write it with writer.write_json"
            ) from exc
        # a manifest written by write_json was validated then; anything else is checked now
        problem = None if mine else manifest_problem(doc)
        if problem is None:
            problem = check_referenced_files(tmp, doc)
        if problem is not None:
            raise BundleError(
                f"refusing to create {self._out}: invalid {MANIFEST_NAME}: {problem}; "
                "fix the manifest (see docs/bundle.md)"
            )
        self._move_into_place(tmp)

    def _move_into_place(self, tmp: Path) -> None:
        out = self._out
        # the folder may have changed during the build: check it again just before
        check_apart(out, self._protect)
        check_replaceable(out, self._force, is_bundle_folder, "a dmpano bundle")
        try:
            mark_complete(tmp)
            if out.exists() or out.is_symlink():
                trash = temporary_folder(out, "old")
                out.rename(trash)
                try:
                    tmp.rename(out)
                except BaseException:
                    with contextlib.suppress(OSError):
                        trash.rename(out)
                    raise
                if trash.is_symlink():  # a link to the old bundle: the link goes, not its target
                    trash.unlink()
                else:
                    shutil.rmtree(trash, ignore_errors=True)
            else:
                tmp.rename(out)
        except OSError as exc:
            raise OutputError(
                f"cannot move the new bundle into {out}: {exc.strerror or exc}; "
                "check the output path"
            ) from exc

    # ---- helpers -------------------------------------------------------------------
    def write_image(self, name: str, img: np.ndarray, quality: int = 92) -> Path:
        """Write an image into the bundle; the format comes from the extension.

        Parameters
        ----------
        name : str
            File name inside the bundle, e.g. ``"panorama.jpg"`` (sub-folders are created).
        img : ndarray, shape (H, W), (H, W, 3) or (H, W, 4), uint8
            BGR(A) channel order (alpha: PNG or WebP).
        quality : int
            JPEG or WebP quality 1-100 (ignored for other formats).

        Returns
        -------
        pathlib.Path
            The file written (inside the temporary folder).
        """
        check_param(
            isinstance(quality, int) and not isinstance(quality, bool) and 1 <= quality <= 100,
            "quality",
            "an int in [1, 100]",
            quality,
        )
        dest = _inner_path(self.path, name)
        dest.parent.mkdir(parents=True, exist_ok=True)
        params = None
        if dest.suffix.lower() in (".jpg", ".jpeg"):
            params = [cv2.IMWRITE_JPEG_QUALITY, quality]
        elif dest.suffix.lower() == ".webp":  # lossy, with its alpha channel
            params = [cv2.IMWRITE_WEBP_QUALITY, quality]
        return imwrite(dest, img, params)

    def write_json(self, name: str, obj: object) -> Path:
        """Write ``obj`` as JSON (UTF-8, trailing newline) into the bundle, laid out by
        :func:`~dmpano.bundle.jsonfile.dumps_lines` (a frame or sprite a line).

        numpy scalars and arrays are converted; NaN and infinity are refused. Writing
        ``manifest.json`` also validates it against the schema right away (the images it
        names are checked at the end of the ``with`` block).

        Parameters
        ----------
        name : str
            File name inside the bundle, e.g. ``"manifest.json"``.
        obj : object
            JSON-ready data (see :func:`to_json_ready`).

        Returns
        -------
        pathlib.Path
            The file written (inside the temporary folder).

        Raises
        ------
        ParameterError
            ``obj`` holds NaN/inf or a type JSON cannot hold.
        BundleError
            ``name`` is ``manifest.json`` and ``obj`` is not a valid manifest.
        """
        dest = _inner_path(self.path, name)
        try:
            # numpy's types converted as the C encoder meets them: walking the document
            # first (to_json_ready) cost 0.6 s a write on a manifest of 380 frames and 76
            # tracks
            text = dumps_lines(obj, default=_plain) + "\n"
        except (TypeError, ValueError) as exc:
            to_json_ready(obj)  # raises, naming the offending value's JSON path
            raise ParameterError(f"obj: {exc}; JSON cannot hold it") from exc
        is_manifest = dest == self.path / MANIFEST_NAME
        if is_manifest:
            doc = json.loads(text)  # exactly what the file holds, in plain types
            problem = manifest_problem(doc)
            if problem is not None:
                raise BundleError(
                    f"refusing to write {MANIFEST_NAME} for {self._out}: {problem}; "
                    "fix the manifest (see docs/bundle.md)"
                )
        dest.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(dest, text)
        if is_manifest:
            self._validated = (text.encode("utf-8"), doc)
        return dest
