"""The one error hierarchy of dmpano.

Every error raised at a public boundary derives from :class:`DmpanoError`; the CLI
prints ``str(error)`` as one line and exits non-zero, without a traceback.
"""

from __future__ import annotations


class DmpanoError(Exception):
    """Base class of every error dmpano raises on purpose."""

    #: process exit code used by the CLI for this error class
    exit_code: int = 2


class InputError(DmpanoError):
    """The input (video, folder, glob, image) cannot be used; the message says why and the fix."""


class ParameterError(DmpanoError, ValueError):
    """A parameter at a public boundary has the wrong type or value.

    The message names the parameter, what was expected and what came.
    """


class BundleError(DmpanoError):
    """A bundle on disk is missing, corrupt or of an unknown version."""


class OutputError(DmpanoError):
    """An output path cannot be written (exists without ``--force``, not writable, ...)."""


def check_param(ok: bool, name: str, expected: str, got: object) -> None:
    """Raise :class:`ParameterError` naming ``name``, what was ``expected`` and what came.

    Parameters
    ----------
    ok : bool
        The condition that must hold.
    name : str
        Parameter name as the caller spells it.
    expected : str
        Human description of an acceptable value.
    got : object
        The value that came (its ``repr`` goes into the message).
    """
    if not ok:
        raise ParameterError(f"{name}: expected {expected}, got {got!r}")
