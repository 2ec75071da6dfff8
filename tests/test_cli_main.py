"""The console entry point: parse errors and bad values end in one line and exit status 2."""

from __future__ import annotations

import subprocess
import sys

import pytest


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "uavsearch", *args], capture_output=True, text=True, timeout=120
    )


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("simulate", "--bogus"), "No such option: --bogus"),
        (("simulate", "--pairs", "abc"), "'--pairs'"),
        (("no-such-command",), "No such command"),
        (("simulate", "--pairs", "9"), "--pairs: must be in 1..6"),
        (("bound", "--detection-accuracy", "1.5"), "--detection-accuracy"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, needle):
    proc = _run(*args)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: ") and needle in lines[0]
    assert "Traceback" not in proc.stderr


def test_good_input_exits_0():
    proc = _run("bound", "--detection-accuracy", "0.6", "--pairs", "4")
    assert proc.returncode == 0, proc.stderr
    assert "1.4418e-03" in proc.stdout
