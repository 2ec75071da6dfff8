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


def test_help_keeps_units_and_shows_no_bool_metavar():
    bound = _run("bound", "--help")
    assert bound.returncode == 0
    assert "Mission time [s]" in bound.stdout and "Mean slot length [s]" in bound.stdout
    train = _run("train", "--help")
    assert "<bool>" not in train.stdout and "--quiet" in train.stdout


@pytest.mark.parametrize("args", [(), ("figure",)])
def test_a_bare_command_prints_its_help_not_an_error(args):
    """``uavsearch`` (or a command group) without arguments: its help on stdout, no "error:"
    line; exit 2 as click's no-args-is-help does."""
    res = _run(*args)
    assert res.returncode == 2
    assert res.stdout.startswith("Usage: uavsearch") and "Commands:" in res.stdout
    assert "error" not in res.stdout + res.stderr


def _interrupt(
    args: list[str], ready: str, tmp_path, sig: int | None = None
) -> subprocess.CompletedProcess[str]:
    """Start ``uavsearch ARGS``, wait for ``ready`` on stderr, send ``sig`` (default SIGINT,
    Ctrl-C)."""
    import signal
    import time

    proc = subprocess.Popen(
        [sys.executable, "-m", "uavsearch", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
    )
    assert proc.stderr is not None
    seen = ""
    deadline = time.monotonic() + 120
    while ready not in seen and time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line and proc.poll() is not None:
            break
        seen += line
    assert ready in seen, seen
    time.sleep(1.0)  # inside the training loop
    proc.send_signal(signal.SIGINT if sig is None else sig)
    out, err = proc.communicate(timeout=120)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, seen + err)


def test_ctrl_c_in_train_exits_130(tmp_path):
    args = ["train", "--algo", "ma_td3", "--scale", "quick", "--results", "res"]
    proc = _interrupt(args, "cell ", tmp_path)
    assert proc.returncode == 130, proc.stderr
    assert "interrupted; nothing was written" in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "res").exists()


def test_sigterm_in_train_stops_as_ctrl_c_does(tmp_path):
    """A scheduler's (or ``timeout``'s) SIGTERM takes the Ctrl-C path: one line, exit 130,
    nothing written; it used to kill the process where it stood."""
    import signal

    args = ["train", "--algo", "ma_td3", "--scale", "quick", "--results", "res"]
    proc = _interrupt(args, "cell ", tmp_path, signal.SIGTERM)
    assert proc.returncode == 130, proc.stderr
    assert "interrupted; nothing was written" in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "res").exists()


def test_ctrl_c_in_reproduce_exits_130(tmp_path):
    from pathlib import Path

    sweeps = Path(__file__).resolve().parents[1] / "sweeps"
    args = ["reproduce", "convergence", "--scale", "quick", "--backend", "serial",
            "--results", "res", "--out", "figs", "--sweeps", str(sweeps)]  # fmt: skip
    proc = _interrupt(args, "] start ", tmp_path)
    assert proc.returncode == 130, proc.stderr
    assert "interrupted; re-run the same command to resume" in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "figs").exists()


def test_main_leaves_the_sigterm_handler_as_it_found_it(monkeypatch):
    """main() runs a command with SIGTERM as Ctrl-C, then puts the caller's handler back (an
    in-process caller, e.g. a test, is not left with it)."""
    import signal

    from uavsearch.cli import main

    before = signal.getsignal(signal.SIGTERM)
    monkeypatch.setattr(sys, "argv", ["uavsearch", "simulate", "--pairs", "9"])
    with pytest.raises(SystemExit):
        main()
    assert signal.getsignal(signal.SIGTERM) is before
