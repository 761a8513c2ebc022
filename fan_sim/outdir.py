"""The output folder of a run (`--out`), checked before anything flies: a run never ends
in a write error after the flight, and never overwrites an earlier run unasked.

The rule: `--out` is a folder, or does not exist yet, on a real, writable file system
(not under a file, not in /proc or /sys, not on a read-only mount). A folder that holds
a run — a summary.json, whether that run completed or not, or a recording.rrd without
one (an interrupted run) — is written into only with `--force`; the message says which
it holds. A run refused on bad input writes nothing, so it never blocks its own rerun.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

VIRTUAL_FILE_SYSTEMS = (Path("/proc"), Path("/sys"))
RUN_FILES = ("summary.json", "recording.rrd")


class OutDirError(ValueError):
    """--out cannot take a run; str() says why and what to do."""


def check_out_dir(out: Path, force: bool) -> None:
    """Raise OutDirError unless a run can be written into `out`."""
    absolute = Path(os.path.abspath(out.expanduser()))
    existing = absolute
    while not existing.exists():
        existing = existing.parent
    real = existing.resolve()
    for virtual in VIRTUAL_FILE_SYSTEMS:
        if real == virtual or virtual in real.parents:
            raise OutDirError(f"--out {out} is in {virtual}, a virtual file system; give a "
                              f"folder on disk")
    if not existing.is_dir():
        if existing == absolute:
            raise OutDirError(f"--out {out} is a file, not a folder; give a folder path")
        raise OutDirError(f"--out {out} lies under {existing}, which is a file, not a folder; "
                          f"give a folder path")
    if existing == absolute and not force:
        _check_no_run(out, absolute)
    _check_writable(out, existing)


def _check_no_run(out: Path, folder: Path) -> None:
    summary = folder / "summary.json"
    if summary.exists():
        try:
            completed = json.loads(summary.read_text()).get("completed")
        except (OSError, ValueError, AttributeError):
            completed = None
        what = ("a completed run" if completed is True else
                "a failed or interrupted run (completed: false)" if completed is False else
                "a run")
        raise OutDirError(f"--out {out} already holds {what} (summary.json); choose another "
                          f"folder, or pass --force to write over it")
    if (folder / "recording.rrd").exists():
        raise OutDirError(f"--out {out} holds a recording.rrd without a summary.json (an "
                          f"interrupted run?); choose another folder, or pass --force to "
                          f"write over it")


def _check_writable(out: Path, folder: Path) -> None:
    try:
        fd, probe = tempfile.mkstemp(prefix=".fan-write-check-", dir=folder)
    except OSError as exc:
        raise OutDirError(f"--out {out}: cannot write in {folder} ({exc.strerror or exc}); "
                          f"give a writable folder") from None
    os.close(fd)
    os.unlink(probe)
