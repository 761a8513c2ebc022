"""Stop requests from signals: taken once, raised while nothing polls, set while a
mission polls, and later signals ignored (so writing results is never cut short)."""

from __future__ import annotations

import os
import signal

import pytest

from fan_core.stop import Interrupted, StopRequest, stop_on_signals


def _restore() -> None:
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.default_int_handler if s == signal.SIGINT else signal.SIG_DFL)


@pytest.mark.parametrize("signum,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_during_set_up_raises_once(signum: int, code: int) -> None:
    stop = StopRequest()
    try:
        with pytest.raises(Interrupted) as err, stop_on_signals(stop):
            os.kill(os.getpid(), signum)
        assert err.value.signum == signum and stop.exit_code == code
        # After the stop, further signals are ignored, also outside the block.
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.reason == signal.Signals(signum).name
    finally:
        _restore()


def test_a_signal_while_polled_only_sets_the_request(capsys: pytest.CaptureFixture[str]
                                                     ) -> None:
    stop = StopRequest()
    stop.polled = True
    try:
        with stop_on_signals(stop):
            os.kill(os.getpid(), signal.SIGTERM)
            os.kill(os.getpid(), signal.SIGINT)
            os.kill(os.getpid(), signal.SIGINT)
            assert stop.is_set() and stop.reason == "SIGTERM" and stop.exit_code == 143
        assert capsys.readouterr().err.count("already stopping") == 2
    finally:
        _restore()


def test_without_a_signal_the_handlers_are_given_back() -> None:
    before = signal.getsignal(signal.SIGTERM)
    with stop_on_signals(StopRequest()):
        assert signal.getsignal(signal.SIGTERM) is not before
    assert signal.getsignal(signal.SIGTERM) is before
