"""What every layer shares: a run's events as JSON, and blocks that a stop signal cannot cut in two."""

import signal

import pytest

from common import Event, event_dicts, signals_deferred


def test_an_event_is_json_with_its_time_level_and_text():
    assert event_dicts([Event(1.25, "WARN", "deviation")]) == [{"time_h": 1.25, "level": "WARN", "text": "deviation"}]


@pytest.mark.parametrize("name", ["SIGINT", "SIGTERM", "SIGHUP"])
def test_a_stop_signal_inside_a_block_reaches_its_handler_after_the_block(name):
    """The terminal closed (SIGHUP) during a step log's send once cut the send in two, and the run's last send
    recorded 178 rows twice: every stop signal the command line handles waits for the block's end."""
    number = getattr(signal, name)
    received = []
    previous = signal.signal(number, lambda signum, frame: received.append(signum))
    try:
        with signals_deferred():
            signal.raise_signal(number)
            assert received == []
        assert received == [number]
    finally:
        signal.signal(number, previous)
