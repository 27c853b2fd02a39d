"""A stopped run leaves nothing behind (issue 13, item 9): SIGTERM runs the Ctrl-C cleanup,
a run killed outright (SIGKILL) leaves a temporary folder that never opens as a bundle and
that the next run on the same output removes, and ``dmpano view`` stopped by SIGTERM
removes its temporary site folder."""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dmpano.bundle import Bundle, BundleWriter
from dmpano.errors import BundleError
from dmpano.io.atomic import INCOMPLETE_MARKER, stale_folders
from dmpano.synth import SweepConfig, bundled_panorama, write_sweep

SRC = Path(__file__).resolve().parents[1] / "src"
#: 150° in 61 frames of 192 x 144: a build of several seconds, long enough to be stopped
SWEEP = SweepConfig(
    width=192, height=144, focal_px=192.0, seed=1, pan_deg=150.0, overlap_deg=0.0,
    pan_speed_deg=2.5,
)  # fmt: skip
#: how often (at most) the tests look for the build's temporary folder, 10 ms apart
POLLS = 3000

#: runs ``dmpano`` with the report stage replaced by a SIGKILL of the process itself
KILLED_IN_REPORT = """
import os, signal, sys
import dmpano.pipeline
def kill(*args, **kwargs):
    os.kill(os.getpid(), signal.SIGKILL)
dmpano.pipeline.write_report_step = kill
from dmpano.cli import main
sys.exit(main(sys.argv[1:]))
"""


def env() -> dict:
    return {**os.environ, "PYTHONPATH": str(SRC)}


def digest(root: Path) -> dict[str, str]:
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def hidden_siblings(out: Path) -> list[str]:
    return sorted(p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}."))


def _spawned_pid() -> int:
    """The id of a process that has exited (and been reaped)."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait(timeout=60)
    return p.pid


@pytest.fixture(scope="module")
def frames(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("signal") / "sweep"
    write_sweep(bundled_panorama(), root, SWEEP, video="none", verify_video=False, cylinder=False)
    return root / "frames"


@pytest.fixture(scope="module")
def old_bundle(tmp_path_factory, frames) -> Path:
    """A bundle of the sweep's first 16 frames (the one a stopped run must leave as it was)."""
    from dmpano.pipeline import build

    out = tmp_path_factory.mktemp("signal_bundle") / "b"
    build(frames, out, stop=16)
    return out


@pytest.fixture
def out(tmp_path, old_bundle) -> Path:
    dest = tmp_path / "out"
    shutil.copytree(old_bundle, dest)
    return dest


def wait_for_temporary(proc: subprocess.Popen, out: Path) -> Path:
    """The build's temporary folder once it exists (the build is then under way)."""
    for _ in range(POLLS):
        found = [
            p
            for p in out.parent.glob(f".{out.name}.tmp-*")
            if p.is_dir() and not p.name.endswith(".new")  # staging: renamed once marked
        ]
        if found:
            return found[0]
        assert proc.poll() is None, proc.communicate(timeout=60)
        time.sleep(0.01)
    raise AssertionError("the build never created its temporary folder")


def test_sigterm_stops_a_build_like_ctrl_c(frames, out):
    before = digest(out)
    proc = subprocess.Popen(
        [sys.executable, "-m", "dmpano", "build", str(frames), "-o", str(out), "--force"],
        env=env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        tmp = wait_for_temporary(proc, out)
        assert (tmp / INCOMPLETE_MARKER).is_file()  # marked from the start
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:  # a failed check above: leave no build running
            proc.kill()
            proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "Traceback" not in err
    assert err.splitlines()[-1] == "dmpano: terminated"
    assert hidden_siblings(out) == []  # no temporary folder left
    assert digest(out) == before  # the old bundle as it was
    Bundle.open(out)


def test_a_build_killed_in_the_report_stage_leaves_no_bundle_and_the_next_run_cleans_up(
    frames, out
):
    before = digest(out)
    argv = ["build", str(frames), "-o", str(out), "--force", "--stop", "12"]
    proc = subprocess.run(
        [sys.executable, "-c", KILLED_IN_REPORT, *argv],
        env=env(),
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    left = [out.parent / name for name in hidden_siblings(out)]
    assert len(left) == 1 and (left[0] / "manifest.json").is_file()  # complete but for the report
    with pytest.raises(BundleError, match="unfinished output of a build that was stopped"):
        Bundle.open(left[0])
    assert digest(out) == before
    assert stale_folders(out, "tmp") == left  # its process is gone

    again = subprocess.run(
        [sys.executable, "-m", "dmpano", *argv, "--quiet"],
        env=env(),
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert again.returncode == 0, again.stderr
    assert hidden_siblings(out) == []
    assert Bundle.open(out).frames == 12
    assert not (out / INCOMPLETE_MARKER).exists()


def test_only_a_dead_process_leftovers_are_removed(tmp_path, old_bundle):
    out = tmp_path / "b"
    shutil.copytree(old_bundle, out)
    dead = _spawned_pid()
    mine = tmp_path / f".b.tmp-{os.getpid()}-{'a' * 12}"  # a live run's (this process)
    stale = tmp_path / f".b.tmp-{dead}-{'b' * 12}"
    staged = tmp_path / f".b.tmp-{dead}-{'d' * 12}.new"  # killed before it was marked
    other = tmp_path / f".b.tmp-{dead}-notours"  # not a name dmpano makes
    for folder in (mine, stale, staged, other):
        folder.mkdir()
    BundleWriter(out, force=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["b", mine.name, other.name])


def test_an_old_bundle_moved_away_by_a_killed_run_is_restored(tmp_path, old_bundle):
    out = tmp_path / "b"
    moved = tmp_path / f".b.old-{_spawned_pid()}-{'c' * 12}"
    shutil.copytree(old_bundle, moved)  # killed between its two renames: no b
    BundleWriter(out, force=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b"]
    assert digest(out) == digest(old_bundle)


def test_view_stopped_by_sigterm_removes_its_site_folder(tmp_path, old_bundle):
    dist = tmp_path / "dist"
    dist.mkdir()
    (dist / "index.html").write_text("<!doctype html><title>t</title>")
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    stale = tmpdir / f"dmpano-site-{_spawned_pid()}-abcd1234"  # a killed view's
    stale.mkdir()
    proc = subprocess.Popen(
        [sys.executable, "-m", "dmpano", "view", str(old_bundle), "--port", "0"],
        env={**env(), "DMPANO_VIEWER_DIST": str(dist), "TMPDIR": str(tmpdir)},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        assert "http://127.0.0.1:" in line, line
        names = [p.name for p in tmpdir.iterdir()]
        assert len(names) == 1 and names[0].startswith(f"dmpano-site-{proc.pid}-"), names
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "Traceback" not in err
    assert list(tmpdir.iterdir()) == []
