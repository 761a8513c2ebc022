"""Running the `fan` command line inside a test."""

from __future__ import annotations

import pytest

from fan_sim import cli


def run_fan(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str]:
    """`fan run ARGS`: its exit status (argparse's too) and what it wrote to stderr."""
    try:
        code = cli.main(["run", *args])
    except SystemExit as exc:  # argparse
        code = int(exc.code or 0)
    return code, capsys.readouterr().err
