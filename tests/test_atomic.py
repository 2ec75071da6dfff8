"""Atomic writes and Ctrl-C: a SIGINT during a write arrives after the file is complete."""

from __future__ import annotations

import io
import os
import signal

import pytest
import torch

from uavsearch.atomic import atomic_file, deferred_interrupts


def test_ctrl_c_during_an_atomic_write_arrives_after_the_file_is_in_place(tmp_path):
    before = signal.getsignal(signal.SIGINT)
    target = tmp_path / "part.bin"
    with pytest.raises(KeyboardInterrupt), atomic_file(target) as handle:
        handle.write(b"a")
        os.kill(os.getpid(), signal.SIGINT)
        handle.write(b"b")  # still runs: the signal is held until the write is done
    assert target.read_bytes() == b"ab"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp file left
    assert signal.getsignal(signal.SIGINT) is before


class _InterruptingWriter(io.BytesIO):
    """A file whose second write receives a Ctrl-C, as when one lands inside torch.save."""

    def __init__(self) -> None:
        super().__init__()
        self.writes = 0

    def write(self, data) -> int:  # type: ignore[override]
        self.writes += 1
        if self.writes == 2:
            os.kill(os.getpid(), signal.SIGINT)
        return super().write(data)


def test_ctrl_c_inside_torch_save_is_a_keyboard_interrupt_not_a_runtime_error():
    """Raised inside torch.save's write callback, the KeyboardInterrupt is replaced by the zip
    writer's cleanup error (RuntimeError 'unexpected pos'), which a sweep took for a failed
    cell (retried; the sweep did not stop). Held until the save ends, the Ctrl-C stays a
    KeyboardInterrupt and the checkpoint is whole."""
    payload = {"x": torch.arange(3.0), "rows": list(range(100))}
    with pytest.raises(RuntimeError, match="unexpected pos"):  # the bug, without the deferral
        torch.save(payload, _InterruptingWriter())
    writer = _InterruptingWriter()
    with pytest.raises(KeyboardInterrupt), deferred_interrupts():
        torch.save(payload, writer)
    loaded = torch.load(io.BytesIO(writer.getvalue()), weights_only=True)
    torch.testing.assert_close(loaded["x"], torch.arange(3.0))
    assert loaded["rows"] == list(range(100))


def test_an_error_inside_the_block_still_propagates():
    with pytest.raises(ValueError, match="boom"), deferred_interrupts():
        raise ValueError("boom")


def test_sigterm_handled_as_ctrl_c_is_held_until_the_write_is_done(tmp_path):
    """The console script turns SIGTERM into a KeyboardInterrupt (a scheduler's stop takes the
    Ctrl-C path); inside an atomic write it waits, like Ctrl-C, until the file is in place.
    Afterwards the previous handler is back."""
    from uavsearch.runtime import Terminated, terminate_as_interrupt

    before = signal.getsignal(signal.SIGTERM)
    with terminate_as_interrupt():
        with pytest.raises(Terminated):
            os.kill(os.getpid(), signal.SIGTERM)
        target = tmp_path / "part.bin"
        with pytest.raises(Terminated), atomic_file(target) as handle:
            handle.write(b"a")
            os.kill(os.getpid(), signal.SIGTERM)
            handle.write(b"b")
        assert target.read_bytes() == b"ab"
        assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    assert signal.getsignal(signal.SIGTERM) is before


def test_a_second_ctrl_c_is_not_held():
    """Only the first signal waits for the block: a block that hangs (a Ray start-up that never
    connects) can still be stopped with a second Ctrl-C."""
    reached = []
    with pytest.raises(KeyboardInterrupt), deferred_interrupts():
        os.kill(os.getpid(), signal.SIGINT)  # held
        reached.append("after the first")
        os.kill(os.getpid(), signal.SIGINT)  # goes through
        reached.append("after the second")
    assert reached == ["after the first"]
