"""What every stage's frozen config dataclass shares."""

from __future__ import annotations

from dataclasses import field


def param(default, help_text: str):
    """A config field with its default and the help text the CLI shows for its option."""
    return field(default=default, metadata={"help": help_text})
