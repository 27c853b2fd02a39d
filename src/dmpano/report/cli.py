"""``dmpano report BUNDLE``: write the bundle's ``report.html`` again.

The options are generated from :class:`dmpano.report.ReportConfig`. The chosen pairs'
thumbnails in ``BUNDLE/report/`` are reused; those missing are made from the source
video (``--source``, default the manifest's ``source.path``) when it can be read, else
the page lists those pairs without images and says why.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.console import Console

from dmpano.cli import add_config_options, command_help, config_from_args
from dmpano.io.names import display_path

PREFIX = "report_"


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``dmpano report`` on ``subparsers``."""
    from dmpano.report import ReportConfig

    parser = subparsers.add_parser(
        "report",
        help=command_help("report"),
        description=(
            "Write BUNDLE/report.html, one self-contained page about the build: the motion "
            "over the frames, the pairs of largest residual, the corrections and failures "
            "with their frames, block vectors and difference images, the head-tail closure, "
            "the outputs, time and memory per stage. `dmpano build` writes it too."
        ),
    )
    parser.add_argument("bundle", metavar="BUNDLE", type=Path, help="a bundle folder")
    parser.add_argument(
        "--source",
        metavar="INPUT",
        default=None,
        help="the build's input (video, folder or glob) if it moved (default: the manifest's)",
    )
    parser.add_argument(
        "--refresh",
        action="store_true",
        help="make the pair thumbnails again from the source even when BUNDLE/report has them",
    )
    parser.add_argument(
        "-q", "--quiet", action="store_true", help="print nothing on success (errors still)"
    )
    group = parser.add_argument_group("report parameters", "see dmpano.report.ReportConfig")
    add_config_options(group, ReportConfig, prefix=PREFIX)
    return parser


def run(args: argparse.Namespace) -> int:
    """Run ``dmpano report``; returns 0 (errors are raised as DmpanoError)."""
    from dmpano.bundle import Bundle
    from dmpano.report import ReportConfig, source_reader, write_report

    config = config_from_args(ReportConfig, args, prefix=PREFIX)
    bundle = Bundle.open(args.bundle)  # validates; refuses a folder that is not a bundle
    frames, why = source_reader(bundle.manifest, bundle.path, args.source)
    page = write_report(
        bundle.path,
        config,
        frames,
        manifest=bundle.manifest,
        frames_note=why,
        refresh=args.refresh and frames is not None,
    )
    console = Console(stderr=True, quiet=args.quiet)
    if why is not None:
        console.print(f"note: {why}; stored thumbnails only", highlight=False, soft_wrap=True)
    console.print(display_path(page), highlight=False, soft_wrap=True)
    return 0
