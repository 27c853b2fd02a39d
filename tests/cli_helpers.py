"""What the tests of the command line share: telling its progress lines from the rest of
standard error, and the one-line error check."""

from __future__ import annotations

import re
import subprocess

#: a plain progress line (standard error not a terminal): ``dmpano: motion: started``,
#: ``dmpano: motion: 40 / 100 frames, ...``, ``dmpano: closure: done in 2.5 s``
PROGRESS_LINE = re.compile(r"dmpano: [a-z]+: (started|done|\d+ (/ \d+ )?frames)\b.*")


def other_lines(stderr: str) -> list[str]:
    """The lines of ``stderr`` that are not progress lines."""
    return [ln for ln in stderr.splitlines() if not PROGRESS_LINE.fullmatch(ln)]


def assert_one_error_line(proc: subprocess.CompletedProcess, fragment: str) -> None:
    """Exit code 2, nothing on stdout, and beside the progress one line on stderr:
    ``dmpano: error: ...`` holding ``fragment``."""
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = other_lines(proc.stderr)
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("dmpano: error: ")
    assert fragment in lines[0], lines[0]
    assert proc.stdout == ""
