"""The ``dmpano`` command line: a thin argparse front over the stages.

Each stage provides a module with two functions::

    add_parser(subparsers) -> argparse.ArgumentParser   # registers one subcommand
    run(args: argparse.Namespace) -> int                 # runs it, returns the exit code

:func:`main` registers them all, parses, runs, and turns every
:class:`~dmpano.errors.DmpanoError` into one line ``dmpano: error: <message>`` on stderr
and the error's ``exit_code``. Any other exception is a bug and keeps its traceback.

:func:`add_config_options` / :func:`config_from_args` generate a stage's tuning options
from its frozen config dataclass, so the CLI never repeats a default.
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
import importlib
import logging
import math
import signal
import sys
import time
import types
import typing
from collections.abc import Callable, Mapping, Sequence

from dmpano import __version__
from dmpano.errors import DmpanoError, ParameterError

if typing.TYPE_CHECKING:
    from rich.console import Console

#: every subcommand, in ``--help`` order: the module providing its ``add_parser(subparsers)``
#: and ``run(args)``, and its line in ``dmpano --help``. Only the command being run has its
#: module imported (the others are listed from here), so that ``dmpano --help`` and a
#: command's start do not pay for every stage's imports (NumPy, OpenCV, SciPy, ...).
COMMANDS: dict[str, tuple[str, str]] = {
    "synth": (
        "dmpano.synth.cli",
        "render a ground-truth hand-held 360° sweep from an equirectangular panorama",
    ),
    "motion": (
        "dmpano.motion.cli",
        "estimate inter-frame motion of a video and write motion.json",
    ),
    "build": (
        "dmpano.build_cli",
        "build a panorama bundle (motion, closure, mosaic) from a video",
    ),
    "batch": (
        "dmpano.many.cli",
        "build many videos or still folders at once, on a Dask cluster",
    ),
    "report": (
        "dmpano.report.cli",
        "write a bundle's report.html again (plots, chosen frames, closure, outputs)",
    ),
    "hotspot": (
        "dmpano.bundle.hotspot_cli",
        "add, list or remove the hot spots of a bundle (links, media, travel)",
    ),
    "tour": (
        "dmpano.bundle.tour_cli",
        "make a tour of several bundles: a map, travel links between them",
    ),
    "encode": (
        "dmpano.coding.cli",
        "code a bundle or a video as one small .dmpv file (panorama, cameras, sprites)",
    ),
    "decode": ("dmpano.coding.cli", "rebuild the video of a .dmpv file"),
    "watch": (
        "dmpano.watch.cli",
        "place a later video from the same spot in a bundle and report what changed",
    ),
    "view": ("dmpano.view.cli", "show a bundle or a tour in the browser (local server)"),
    "export": (
        "dmpano.view.cli",
        "write the viewer site of a bundle or a tour as a static folder",
    ),
}


def command_help(name: str) -> str:
    """The ``dmpano --help`` line of the subcommand ``name`` (for its ``add_parser``)."""
    return COMMANDS[name][1]


#: exit code after Ctrl-C (128 + SIGINT, as shells report it)
EXIT_INTERRUPTED = 130
#: exit code after SIGTERM (128 + SIGTERM: ``timeout``, systemd and ``docker stop`` send it)
EXIT_TERMINATED = 143


class Terminated(KeyboardInterrupt):
    """Raised in the main thread on SIGTERM: a ``KeyboardInterrupt`` so that every cleanup
    written for Ctrl-C (temporary folders and files, the viewer's site) runs for it too."""


def _raise_terminated(signum: int, frame: object) -> None:
    raise Terminated()


def handle_sigterm() -> object:
    """Make SIGTERM raise :class:`Terminated` in the main thread (as SIGINT raises
    ``KeyboardInterrupt``); without it the process dies at once and leaves its temporary
    folders behind. Does nothing outside the main thread or where SIGTERM is ignored.

    Returns
    -------
    object
        The previous handler, for ``signal.signal`` to restore; None if nothing changed.
    """
    try:
        previous = signal.getsignal(signal.SIGTERM)
        if previous is signal.SIG_IGN:
            return None  # started with SIGTERM ignored (nohup-like): keep it so
        signal.signal(signal.SIGTERM, _raise_terminated)
    except (ValueError, OSError, AttributeError):
        return None  # not the main thread, or a platform without SIGTERM
    return previous


def _interrupted(exc: KeyboardInterrupt) -> int:
    if isinstance(exc, Terminated):
        print("dmpano: terminated", file=sys.stderr, flush=True)
        return EXIT_TERMINATED
    print("dmpano: interrupted", file=sys.stderr, flush=True)
    return EXIT_INTERRUPTED


_RUN = "_dmpano_run"


class _Parser(argparse.ArgumentParser):
    """argparse's parser with a one-line error: a wrong option prints what was wrong and
    where the options are, not the whole usage (``dmpano build``'s is some 60 lines)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The ``dmpano`` parser (its parsers are of one class: one-line errors).

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments it will parse. Only the command they name gets its options (its
        module imported); the others are listed by name and help line. None registers
        every command in full (for the docs and the tests).
    """
    parser = _Parser(
        prog="dmpano",
        description="Dynamic and multi-resolution 360° panoramas from hand-held video.",
    )
    parser.add_argument("--version", action="version", version=f"dmpano {__version__}")
    subparsers = parser.add_subparsers(title="commands", metavar="COMMAND", required=True)
    # the top level has no option taking a value: the first other word names the command
    chosen = None if argv is None else next((a for a in argv if not a.startswith("-")), "")
    full = None if chosen is None else COMMANDS.get(chosen, ("", ""))[0]
    registered: set[str] = set()
    for name, (module_name, help_text) in COMMANDS.items():
        if name in registered:
            continue  # added with an earlier command of the same module
        if full is not None and module_name != full:
            subparsers.add_parser(name, help=help_text, add_help=False)
            registered.add(name)
            continue
        module = importlib.import_module(module_name)
        before = set(subparsers.choices)
        module.add_parser(subparsers)
        for command in set(subparsers.choices) - before:
            subparsers.choices[command].set_defaults(**{_RUN: module.run})
            registered.add(command)
    return parser


def run_command(func: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    """Run ``func(args)`` and map dmpano's errors and Ctrl-C to one stderr line and a code.

    Returns
    -------
    int
        ``func``'s result; ``error.exit_code`` (2) for a :class:`DmpanoError`; 130 for
        ``KeyboardInterrupt``, 143 for SIGTERM (see :func:`handle_sigterm`). Other
        exceptions propagate with their traceback.
    """
    try:
        code = func(args)
    except DmpanoError as exc:
        print(f"dmpano: error: {one_line(exc)}", file=sys.stderr, flush=True)
        return int(getattr(exc, "exit_code", 2))
    except KeyboardInterrupt as exc:
        return _interrupted(exc)
    return 0 if code is None else int(code)


def one_line(exc: BaseException) -> str:
    """``str(exc)`` folded onto a single line (the class name if the message is empty)."""
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


class _LogLine(logging.Formatter):
    """``dmpano: warning: <message>``, the same shape as the error lines."""

    def format(self, record: logging.LogRecord) -> str:
        return f"dmpano: {record.levelname.lower()}: {one_line(record.getMessage())}"


def setup_logging() -> None:
    """Print dmpano's warnings and errors on stderr as one ``dmpano: warning: ...`` line
    each (once per process; a handler the caller installed on ``dmpano`` wins)."""
    logger = logging.getLogger("dmpano")
    if logger.handlers:
        return
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_LogLine())
    handler.setLevel(logging.WARNING)
    logger.addHandler(handler)


def entry() -> None:
    """The ``dmpano`` process: :func:`main`, then exit. After Ctrl-C or SIGTERM (every
    cleanup already done on the way out of the command) the process ends at once
    (``os._exit``): a decoder thread still inside native code would otherwise meet the
    interpreter's teardown and abort it ("terminate called without an active exception",
    exit -6 instead of 130 / 143)."""
    import contextlib
    import os

    code = main()
    if code in (EXIT_INTERRUPTED, EXIT_TERMINATED):
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(OSError, ValueError):  # a closed or broken stream
                stream.flush()
        os._exit(code)
    sys.exit(code)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``dmpano`` and ``python -m dmpano``; returns the process exit code."""
    setup_logging()
    previous = handle_sigterm()
    try:
        try:
            argv = sys.argv[1:] if argv is None else list(argv)
            args = build_parser(argv).parse_args(argv)
        except KeyboardInterrupt as exc:
            return _interrupted(exc)
        return run_command(getattr(args, _RUN), args)
    finally:
        if previous is not None:  # main() called in-process (tests) leaves no trace
            signal.signal(signal.SIGTERM, previous)


# --- options generated from a config dataclass --------------------------------------------


def _option_name(field_name: str) -> str:
    return "--" + field_name.replace("_", "-")


def _unwrap_optional(hint: object) -> tuple[object, bool]:
    """``X | None`` -> ``(X, True)``; anything else -> ``(hint, False)``."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(hint)) == 2:
            return args[0], True
    return hint, False


def _scalar_parser(kind: type, name: str) -> Callable[[str], object] | None:
    if kind is bool:
        return None
    if isinstance(kind, type) and issubclass(kind, enum.Enum):
        by_text = {str(m.value): m for m in kind} | {m.name.lower(): m for m in kind}

        def parse_enum(text: str) -> object:
            try:
                return by_text[text.lower()]
            except KeyError:
                choices = ", ".join(str(m.value) for m in kind)
                raise argparse.ArgumentTypeError(
                    f"expected one of {choices}, got {text!r}"
                ) from None

        parse_enum.__name__ = name
        return parse_enum
    if kind is float:
        return finite_float
    if kind in (int, str):
        return kind
    return None


def finite_float(text: str) -> float:
    """argparse type: a finite number (``inf`` and ``nan`` would pass every ``>=`` check
    and fail deep inside the pipeline instead)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _metavar(kind: object) -> str:
    if kind is int:
        return "N"
    if kind is float:
        return "X"
    if isinstance(kind, type) and issubclass(kind, enum.Enum):
        return "{" + ",".join(str(m.value) for m in kind) + "}"
    return "TEXT"


def add_config_options(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    config_cls: type,
    *,
    prefix: str = "cfg_",
    option_names: Mapping[str, str] | None = None,
) -> list[str]:
    """Add one ``--field-name`` option per field of the dataclass ``config_cls``.

    The option type comes from the field's annotation (resolved), or else from its
    default's type: ``bool`` fields become ``--flag/--no-flag``
    (``argparse.BooleanOptionalAction``); ``int``, ``float``, ``str`` and ``Enum`` fields
    take one value; ``tuple`` fields take as many values as the default has; ``X | None``
    fields also accept ``none``. The help text is the field's ``metadata["help"]`` plus
    the default. Fields of other types, without a default, or with ``init=False`` are
    not exposed. Options absent from the command line do not appear in the namespace,
    so the dataclass keeps every default (see :func:`config_from_args`).

    Parameters
    ----------
    parser : argparse.ArgumentParser or argument group
    config_cls : type
        A dataclass type.
    prefix : str
        Namespace attribute prefix (``args.cfg_block_size``), avoiding clashes with the
        command's own options.
    option_names : mapping of str to str, optional
        Field name -> option spelling, overriding ``--field-name`` for those fields
        (e.g. ``{"band": "--mosaic-band"}`` when two configs of one command share a name).

    Returns
    -------
    list of str
        The names of the exposed fields.
    """
    if not (isinstance(config_cls, type) and dataclasses.is_dataclass(config_cls)):
        raise ParameterError(f"config_cls: expected a dataclass type, got {config_cls!r}")
    hints = typing.get_type_hints(config_cls)
    names = dict(option_names or {})
    exposed = []
    for f in dataclasses.fields(config_cls):
        if not f.init:
            continue
        flag = names.get(f.name) or _option_name(f.name)
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            continue
        hint, optional = _unwrap_optional(hints.get(f.name, type(default)))
        if not isinstance(hint, type) and typing.get_origin(hint) is not tuple:
            hint = type(default)  # Any, Literal, ...: fall back to the default's type
        shown = default.value if isinstance(default, enum.Enum) else default
        if isinstance(shown, tuple):
            shown = " ".join(map(str, shown))
        text = f.metadata.get("help") or f.name.replace("_", " ")
        help_text = f"{text} (default: {shown})".replace("%", "%%")
        option = dict(dest=prefix + f.name, default=argparse.SUPPRESS, help=help_text)
        if hint is bool or (isinstance(default, bool) and not optional):
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, **option)
            exposed.append(f.name)
            continue
        origin = typing.get_origin(hint) or hint
        if origin is tuple and isinstance(default, tuple) and default:
            elem = type(default[0])
            args = typing.get_args(hint)
            if args and args[0] is not Ellipsis and isinstance(args[0], type):
                elem = args[0]
            parse = _scalar_parser(elem, f.name)
            if parse is None:
                continue
            nargs: int | str = len(default) if Ellipsis not in args else "+"
            parser.add_argument(flag, type=parse, nargs=nargs, metavar=_metavar(elem), **option)
            exposed.append(f.name)
            continue
        parse = _scalar_parser(hint, f.name) if isinstance(hint, type) else None
        if parse is None:
            continue
        if optional:
            inner = parse

            def parse(text: str, _inner=inner) -> object:
                return None if text.lower() == "none" else _inner(text)

            parse.__name__ = getattr(inner, "__name__", f.name)
        parser.add_argument(flag, type=parse, metavar=_metavar(hint), **option)
        exposed.append(f.name)
    return exposed


def config_from_args(
    config_cls: type,
    args: argparse.Namespace,
    *,
    prefix: str = "cfg_",
    option_names: Mapping[str, str] | None = None,
):
    """Build ``config_cls`` from the options :func:`add_config_options` added.

    Only options given on the command line override the dataclass defaults. A
    :class:`~dmpano.errors.ParameterError` from the dataclass's own validation is
    re-raised with the field spelled as its option (``--block-size: expected ...``);
    pass the ``prefix`` and ``option_names`` given to :func:`add_config_options`.
    """
    values = {}
    for f in dataclasses.fields(config_cls):
        if hasattr(args, prefix + f.name):
            value = getattr(args, prefix + f.name)
            values[f.name] = tuple(value) if isinstance(value, list) else value
    try:
        return config_cls(**values)
    except ParameterError as exc:
        message = str(exc)
        names = dict(option_names or {})
        for f in dataclasses.fields(config_cls):
            if message.startswith(f.name + ":"):
                flag = names.get(f.name) or _option_name(f.name)
                raise ParameterError(flag + message[len(f.name) :]) from None
        raise


def options_markdown(config_cls: type, option_names: Mapping[str, str] | None = None) -> str:
    """Markdown table (option, default, meaning) of the options :func:`add_config_options`
    generates for ``config_cls``; ``docs/cli.md`` embeds it (``make docs`` refreshes it).
    """
    parser = argparse.ArgumentParser(add_help=False)
    add_config_options(parser, config_cls, option_names=option_names)
    rows = ["| option | default | meaning |", "|---|---|---|"]
    defaults = {f.name: f.default for f in dataclasses.fields(config_cls)}
    for action in parser._actions:
        name = action.dest.removeprefix("cfg_")
        default = defaults.get(name)
        if isinstance(default, enum.Enum):
            default = default.value
        meaning = (action.help or "").replace("%%", "%").rsplit(" (default: ", 1)[0]
        options = ", ".join(f"`{o}`" for o in action.option_strings)
        rows.append(f"| {options} | {default} | {meaning.replace('|', '/')} |")
    return "\n".join(rows) + "\n"


def replace_between_markers(text: str, name: str, body: str) -> str:
    """Replace what lies between ``<!-- name:start -->`` and ``<!-- name:end -->``."""
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    head, sep, rest = text.partition(start)
    _, sep2, tail = rest.partition(end)
    if not sep or not sep2:
        raise ParameterError(f"text: expected the markers {start} and {end}, got none")
    return f"{head}{start}\n{body}{end}{tail}"


def refresh_docs(path: str = "docs/cli.md") -> None:
    """Rewrite the generated option tables of ``docs/cli.md`` (``make docs``)."""
    from pathlib import Path

    from dmpano.build_cli import mosaic_option_names
    from dmpano.io import atomic_write_text
    from dmpano.mosaic.config import MosaicConfig
    from dmpano.motion import MotionConfig

    doc = Path(path)
    text = doc.read_text(encoding="utf-8")
    text = replace_between_markers(text, "motion-options", options_markdown(MotionConfig))
    mosaic = options_markdown(MosaicConfig, mosaic_option_names())
    text = replace_between_markers(text, "mosaic-options", mosaic)
    from dmpano.multires import MultiresConfig

    text = replace_between_markers(text, "multires-options", options_markdown(MultiresConfig))
    from dmpano.build_cli import objects_option_names
    from dmpano.dynamic import ObjectsConfig

    objects = options_markdown(ObjectsConfig, objects_option_names())
    text = replace_between_markers(text, "objects-options", objects)
    from dmpano.bundle.autolink import AutolinkConfig
    from dmpano.report import ReportConfig

    text = replace_between_markers(text, "report-options", options_markdown(ReportConfig))
    text = replace_between_markers(text, "autolink-options", options_markdown(AutolinkConfig))
    atomic_write_text(doc, text)


# --- progress bars shared by the stage commands ------------------------------------------


class StageProgress:
    """The progress of a run's stages, fed by the pipeline's ``progress`` callback.

    On a terminal, one rich bar per stage. Anywhere else (standard error sent to a file, a
    CI log, a server) rich draws nothing, so plain lines are written instead::

        dmpano: motion: 120 / 246 frames, 35.2 frames/s, 3.4 s
        dmpano: motion: done, 246 frames in 7.0 s (35.1 frames/s)

    one when a stage starts, then at most every ``interval`` seconds, and one when it ends.

    Parameters
    ----------
    console : rich.console.Console
        Where the progress goes (stderr).
    quiet : bool
        Write nothing (``--quiet``).
    interval : float
        Seconds between two plain lines of one stage.
    clock : callable, optional
        The time in seconds (``time.monotonic``; tests pass their own).
    """

    def __init__(
        self,
        console: Console,
        *,
        quiet: bool,
        interval: float = 5.0,
        clock: Callable[[], float] | None = None,
    ) -> None:
        self._console = console
        self._plain = not quiet and not console.is_terminal
        self._quiet = quiet
        self._interval = float(interval)
        self._clock = time.monotonic if clock is None else clock
        self._progress = None
        self._tasks: dict[str, object] = {}
        # plain lines: the running stage and its figures
        self._stage: str | None = None
        self._done = 0
        self._total: int | None = None
        self._started = self._last_line = 0.0
        if not quiet and not self._plain:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._progress = Progress(
                TextColumn("{task.description:<7}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("frames"),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                console=console,
            )

    def __enter__(self) -> StageProgress:
        if self._progress is not None:
            self._progress.__enter__()
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if self._progress is not None:
            self._progress.__exit__(exc_type, *exc)
        elif self._plain and exc_type is None:
            self._end_stage()

    def update(self, stage: str, advance: int, total: int | None) -> None:
        """The pipeline's ``progress(stage, advance, total)`` callback.

        The first call of a stage starts it and ends the earlier stages (their frame count
        may have been an estimate, as a video's often is: a bar is completed at the count
        reached). ``advance`` 0 with ``total`` None announces a stage that counts no frames
        (a plain line, no bar).
        """
        if self._plain:
            self._plain_update(stage, advance, total)
        elif self._progress is not None:
            bars = self._progress
            if stage not in self._tasks:
                for task in self._tasks.values():
                    done = bars.tasks[task].completed
                    bars.update(task, total=done, completed=done)
                if total is None and not advance:
                    return  # a stage only announced (it counts no frames): no bar
                self._tasks[stage] = bars.add_task(stage, total=total)
            bars.advance(self._tasks[stage], advance)

    # --- plain lines -------------------------------------------------------------------

    def _line(self, text: str) -> None:
        print(f"dmpano: {text}", file=self._console.file, flush=True)

    def _rate(self, now: float) -> str:
        seconds = now - self._started
        rate = self._done / seconds if seconds > 0 else math.nan
        return "—" if not math.isfinite(rate) else f"{rate:.1f}"

    def _plain_update(self, stage: str, advance: int, total: int | None) -> None:
        now = self._clock()
        if stage != self._stage:
            self._end_stage()
            self._stage, self._done, self._started = stage, 0, now
            self._line(f"{stage}: started" + ("" if total is None else f", {total} frames"))
            self._last_line = now
        self._done += int(advance)
        self._total = total
        if now - self._last_line >= self._interval:
            of = "" if total is None else f" / {total}"
            self._line(
                f"{stage}: {self._done}{of} frames, {self._rate(now)} frames/s, "
                f"{now - self._started:.1f} s"
            )
            self._last_line = now

    def _end_stage(self) -> None:
        if self._stage is None:
            return
        now = self._clock()
        seconds = f"{now - self._started:.1f} s"
        if self._done:
            self._line(f"{self._stage}: done, {self._done} frames in {seconds} "
                       f"({self._rate(now)} frames/s)")  # fmt: skip
        else:  # a stage that counts no frames (the camera solve, the writing)
            self._line(f"{self._stage}: done in {seconds}")
        self._stage = None
