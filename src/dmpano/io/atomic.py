"""Atomic output files: write to a temporary name in the same folder, then ``os.replace``.

A reader never sees a half-written output: either the old file (or none) or the new one.
On any exception, ``KeyboardInterrupt`` included, the temporary file is removed and the
destination is left as it was.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import re
import secrets
import shutil
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

from dmpano.errors import OutputError, check_param
from dmpano.io.names import display_path

_log = logging.getLogger(__name__)

#: written first into every temporary output folder and removed just before its rename:
#: a folder holding it is an unfinished output (a killed run), never a bundle or a site
INCOMPLETE_MARKER = ".dmpano-incomplete"


def write_fix(exc: OSError) -> str:
    """The fix to suggest for a failed write: room on the disk for ``ENOSPC`` (and a full
    quota), else the path and its permissions."""
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return "free some space or choose an output on another disk"
    return "check the output path and its permissions"


def check_output_path(path: str | os.PathLike) -> Path:
    """Raise :class:`OutputError` if ``path`` cannot be an output file; return it as a Path.

    Cheap (no file is created): call it before long work so that a bad ``-o`` fails first.
    """
    path = Path(path)
    parent = path.parent
    if not parent.is_dir():
        what = "is not a folder" if parent.exists() else "does not exist"
        raise OutputError(
            f"cannot write {path}: the folder {parent} {what}; "
            "create it or choose another output path"
        )
    if path.is_dir():
        raise OutputError(f"cannot write {path}: it is a folder; choose a file name instead")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(
            f"cannot write {path}: the folder {parent} is not writable; fix its permissions "
            "or choose another output path"
        )
    return path


def temporary_sibling(path: Path) -> Path:
    """A fresh, unused name next to ``path`` that keeps its suffix.

    ``out/motion.json`` -> ``out/.motion.json.3f9a0c1b.tmp.json``. Keeping the suffix lets
    writers that pick a format from the extension (``cv2.imwrite``, ``cv2.VideoWriter``)
    write the temporary file directly. The leading dot hides it from folder listings.
    """
    return path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp{path.suffix}")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Context manager yielding a temporary path to write; it becomes ``path`` on success.

    The caller creates and fills the yielded file (any writer). When the ``with`` body ends
    without an exception, the file is flushed to disk and moved onto ``path`` with
    ``os.replace`` (atomic on POSIX and Windows within one folder). If the body raises
    (``KeyboardInterrupt`` and ``SystemExit`` included) the temporary file is removed,
    ``path`` is untouched and the exception propagates.

    Parameters
    ----------
    path : str or os.PathLike
        The destination file. Its folder must exist; an existing file is replaced.

    Yields
    ------
    pathlib.Path
        The temporary file to write, in the same folder and with the same suffix.

    Raises
    ------
    OutputError
        The folder does not exist or is not writable, ``path`` is a folder, the body wrote
        nothing, or the final move failed.

    Examples
    --------
    >>> with atomic_path("frame.png") as tmp:  # doctest: +SKIP
    ...     cv2.imwrite(str(tmp), image)
    """
    check_param(isinstance(path, (str, os.PathLike)), "path", "a str or os.PathLike", path)
    dest = Path(path)
    check_output_path(dest)
    tmp = temporary_sibling(dest)
    try:
        yield tmp
        if not tmp.is_file():
            raise OutputError(
                f"cannot write {dest}: nothing was written to the temporary file {tmp}"
            )
        _fsync_file(tmp)
        try:
            os.replace(tmp, dest)
        except OSError as exc:
            raise OutputError(
                f"cannot write {dest}: {exc.strerror or exc}; {write_fix(exc)}"
            ) from exc
    except BaseException:
        _remove_quietly(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str, *, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_path`).

    Parameters
    ----------
    path : str or os.PathLike
        Destination file; its folder must exist.
    text : str
        The whole content. Written as is (no newline translation).
    encoding : str
        Text encoding, UTF-8 by default.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    OutputError
        The file cannot be written (see :func:`atomic_path`).
    """
    check_param(isinstance(text, str), "text", "a str", type(text).__name__)
    return atomic_write_bytes(path, text.encode(encoding))


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`).

    Parameters
    ----------
    path : str or os.PathLike
        Destination file; its folder must exist.
    data : bytes
        The whole content.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    check_param(
        isinstance(data, (bytes, bytearray, memoryview)), "data", "bytes", type(data).__name__
    )
    with atomic_path(path) as tmp:
        try:
            with open(tmp, "xb") as fh:
                fh.write(data)
        except OSError as exc:
            raise OutputError(
                f"cannot write {path}: {exc.strerror or exc}; {write_fix(exc)}"
            ) from exc
    return Path(path)


def _fsync_file(path: Path) -> None:
    """Flush ``path``'s content to disk (best effort: some file systems refuse)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _remove_quietly(path: Path) -> None:
    with contextlib.suppress(FileNotFoundError, IsADirectoryError, PermissionError):
        path.unlink()


def make_folder(path: Path, option: str = "--debug") -> Path:
    """Create a folder (and its parents) for extra outputs, or raise OutputError saying why
    and which option to change."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(
            f"cannot create the folder {path}: {exc.strerror or exc}; choose another {option}"
        ) from exc
    return path


def _resolved(path: str | os.PathLike) -> Path:
    """``path`` absolute, symbolic links followed (the parts that exist)."""
    return Path(os.path.abspath(os.fspath(path))).resolve()


def check_apart(
    output: str | os.PathLike,
    inputs: Iterable[str | os.PathLike],
    option: str = "-o",
) -> None:
    """Raise :class:`OutputError` if ``output`` is, contains or lies inside an input.

    Paths are compared resolved (absolute, symbolic links followed), so ``frames/.``, a
    link to ``frames`` and ``../x/frames`` are all ``frames``. Writing there would replace
    or delete the input (``--force``), or put the output where the next run reads it.

    Parameters
    ----------
    output : str or os.PathLike
        The file or folder to be written (it need not exist).
    inputs : iterable of str or os.PathLike
        The files and folders that must survive untouched.
    option : str
        The option that names ``output``, for the fix in the message.

    Raises
    ------
    OutputError
        The message names both paths and the fix.
    """
    out = _resolved(output)
    for given in inputs:
        inp = _resolved(given)
        if out == inp:
            problem = f"it is the input {display_path(given)}"
        elif inp.is_relative_to(out):
            problem = f"it contains the input {display_path(given)}"
        elif out.is_relative_to(inp):
            problem = f"it lies inside the input {display_path(given)}"
        else:
            continue
        raise OutputError(
            f"refusing to write {display_path(output)}: {problem}, which must not be "
            f"replaced or deleted; choose an output ({option}) outside the input"
        )


def check_replaceable(
    folder: str | os.PathLike,
    force: bool,
    is_ours: Callable[[Path], bool],
    what: str,
) -> None:
    """Raise :class:`OutputError` unless the output folder ``folder`` may be written.

    A folder that does not exist may; an existing one only with ``force``, and then only
    when it is empty or ``is_ours(folder)`` (a folder this command wrote before): ``--force``
    replaces an old output, never a folder of the user's own files.

    Parameters
    ----------
    folder : str or os.PathLike
        The output folder.
    force : bool
        Whether ``--force`` was given.
    is_ours : callable(Path) -> bool
        Recognises an output of the command (cheap: a marker file, not a full check).
    what : str
        What such an output is called (``"a dmpano bundle"``), for the message.

    Raises
    ------
    OutputError
        ``folder`` exists and is not a folder, exists without ``force``, or is neither
        empty nor ``what``.
    """
    out = Path(folder)
    if not (out.exists() or out.is_symlink()):
        return
    name = display_path(out)
    if not out.is_dir():
        raise OutputError(f"{name} exists and is not a folder; choose another output path")
    if not force:
        raise OutputError(f"{name} exists; pass --force to replace it")
    try:
        with os.scandir(out) as entries:
            empty = next(entries, None) is None
    except OSError as exc:
        raise OutputError(
            f"cannot read the folder {name}: {exc.strerror or exc}; check its permissions"
        ) from exc
    if not empty and not is_ours(out):
        raise OutputError(
            f"refusing to replace {name}: it is neither empty nor {what}, and --force replaces "
            "only those; move its files away or choose another output folder"
        )


def created_parents(folder: Path) -> list[Path]:
    """The missing ancestors of ``folder``, outermost first (what ``mkdir -p`` creates)."""
    missing = []
    parent = Path(folder).parent
    while not parent.exists() and parent != parent.parent:
        missing.append(parent)
        parent = parent.parent
    return missing[::-1]


def remove_empty_folders(folders: Iterable[Path]) -> None:
    """Remove the folders among ``folders`` that are empty, innermost first (a failed run
    leaves no parent folders it created)."""
    for folder in sorted(folders, key=lambda p: len(p.parts), reverse=True):
        with contextlib.suppress(OSError):
            folder.rmdir()


# --- temporary output folders: named after their process, marked until renamed ------------


def temporary_folder(out: Path, kind: str) -> Path:
    """A fresh hidden sibling name of the output folder ``out``, carrying this process id.

    ``out/../.NAME.<kind>-<pid>-<hex>``: the pid lets a later run on the same output tell a
    dead run's leftovers (:func:`remove_stale_folders`) from a running build's.
    """
    return out.with_name(f".{out.name}.{kind}-{os.getpid()}-{secrets.token_hex(6)}")


_STAGING = ".new"  # suffix of a temporary folder not yet marked incomplete


def make_incomplete_folder(path: Path) -> Path:
    """Create the folder ``path`` holding :data:`INCOMPLETE_MARKER` (raises ``OSError``).

    The folder is made under a staging name, marked, then renamed to ``path``, so that
    ``path`` never exists unmarked (a run killed in between leaves the staging folder,
    which :func:`stale_folders` also finds). :func:`mark_complete` removes the marker just
    before the rename into place.
    """
    staging = path.with_name(path.name + _STAGING)
    staging.mkdir()
    try:
        (staging / INCOMPLETE_MARKER).write_bytes(
            b"an unfinished dmpano output (its run was stopped); safe to delete\n"
        )
        staging.rename(path)
    except OSError:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return path


def mark_complete(path: Path) -> None:
    """Remove :data:`INCOMPLETE_MARKER` from ``path`` (raises ``OSError``)."""
    (path / INCOMPLETE_MARKER).unlink(missing_ok=True)


def put_in_place(tmp: Path, out: Path, old: Path) -> None:
    """Mark the finished temporary folder ``tmp`` complete and rename it to ``out``,
    moving an existing ``out`` to ``old`` first (raises ``OSError``; see
    :func:`undo_put_in_place`). The caller removes ``old`` once this returns."""
    mark_complete(tmp)
    if out.exists():
        os.replace(out, old)
    os.replace(tmp, out)


def undo_put_in_place(tmp: Path, old: Path, out: Path) -> None:
    """After a failure: remove ``tmp`` and give ``out`` back its old folder if it had been
    moved away."""
    shutil.rmtree(tmp, ignore_errors=True)
    if old.exists() and not out.exists():
        os.replace(old, out)


def is_incomplete(folder: Path) -> bool:
    """Whether ``folder`` is an unfinished output (holds :data:`INCOMPLETE_MARKER`)."""
    return (Path(folder) / INCOMPLETE_MARKER).is_file()


def pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists on this machine (True when it cannot be told, so
    that nothing of a running process is ever removed)."""
    if pid <= 0 or os.name != "posix":
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # EPERM: it exists, run by another user
        return True
    return True


def stale_folders(out: Path, kind: str) -> list[Path]:
    """The folders next to ``out`` named by :func:`temporary_folder` for ``kind`` whose
    process is no longer alive (a run killed by SIGKILL, a power cut, ...)."""
    out = Path(out)
    pattern = re.compile(
        re.escape(f".{out.name}.{kind}-") + r"(\d+)-[0-9a-f]{12}" + f"(?:{re.escape(_STAGING)})?"
    )
    found = []
    try:
        with os.scandir(out.parent) as entries:
            for entry in entries:
                m = pattern.fullmatch(entry.name)
                if m and entry.is_dir(follow_symlinks=False) and not pid_alive(int(m[1])):
                    found.append(Path(entry.path))
    except OSError:
        return []
    return sorted(found)


def remove_stale_folders(out: Path, temporary: str, old: str) -> None:
    """Clean up after runs on the output ``out`` that were killed before they could.

    Their temporary folders (``temporary`` kind) are removed. An old output they had moved
    away (``old`` kind) is moved back to ``out`` when ``out`` is missing (the run died
    between its two renames), and removed when ``out`` exists (it died after the new output
    was in place). Only folders of processes no longer alive are touched.
    """
    out = Path(out)
    for tmp in stale_folders(out, temporary):
        shutil.rmtree(tmp, ignore_errors=True)
        if not tmp.exists():
            _log.info("removed %s, left by a run that was stopped", display_path(tmp))
    for trash in stale_folders(out, old):
        if out.exists() or out.is_symlink():
            shutil.rmtree(trash, ignore_errors=True)
            continue
        try:
            trash.rename(out)
        except OSError:
            continue  # left where it is: it may be the user's only copy of the old output
        _log.warning("restored %s, which a stopped run had moved away", display_path(out))
