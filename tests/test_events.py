"""Declared events: a catalogue refuses clashes, and the reporter counts, throttles, logs and queues."""

from __future__ import annotations

import logging

import pytest

from flightsw.base.events import CATALOGUES, Catalogue, Event, EventReporter, Severity, fields_of


@pytest.fixture
def scratch_layer():
    """A catalogue name of the test's own, removed afterwards."""
    yield "test_layer"
    CATALOGUES.pop("test_layer", None)


class FakeClock:
    def __init__(self):
        self.ns = 0

    def __call__(self):
        return self.ns


def test_a_catalogue_refuses_a_clash(scratch_layer):
    ok = Event(9900, "TEST_OK", Severity.INFO, "fine {count}")
    Catalogue(scratch_layer, 9900, (ok,))
    assert fields_of(ok) == ["count"]
    with pytest.raises(ValueError, match="outside"):
        Catalogue("test_other", 9800, (Event(9900, "TEST_ELSEWHERE", Severity.INFO, "x"),))
    with pytest.raises(ValueError, match="declared already"):
        Catalogue("test_other", 9800, (Event(9801, "TEST_OK", Severity.INFO, "x"),))
    with pytest.raises(ValueError, match="UPPER_SNAKE"):
        Catalogue("test_other", 9800, (Event(9802, "lower", Severity.INFO, "x"),))
    with pytest.raises(ValueError, match="declared twice"):
        Catalogue(scratch_layer, 9900, (Event(9901, "TEST_NEW", Severity.INFO, "x"),))
    assert "test_other" not in CATALOGUES
    Catalogue(scratch_layer, 9900, (ok,))  # the same declaration again (a module imported twice) is fine


def test_the_reporter_counts_every_occurrence_and_tells_as_the_throttle_says(caplog):
    clock = FakeClock()
    every = Event(9950, "TEST_EVERY", Severity.CRITICAL, "lost {what}")
    periodic = Event(9951, "TEST_PERIODIC", Severity.WARNING, "slip {n}", throttle_s=1.0)
    once = Event(9952, "TEST_ONCE", Severity.ERROR, "task {task} failed", throttle_s=None, ground=False)
    rep = EventReporter(logging.getLogger("test.events"), clock_ns=clock)
    with caplog.at_level(logging.DEBUG, logger="test.events"):
        told = [rep.emit(every, what="gyro"), rep.emit(every, what="gyro")]
        told += [rep.emit(periodic, n=i) for i in range(3)]
        clock.ns = 1_000_000_001
        told.append(rep.emit(periodic, n=3))
        told += [rep.emit(once, key="a", task="a"), rep.emit(once, key="a", task="a"),
                 rep.emit(once, key="b", task="b")]
        rep.reset(once, key="a")
        told.append(rep.emit(once, key="a", task="a"))
    assert told == [True, True, True, False, False, True, True, False, True, True]
    assert rep.summary() == {"TEST_EVERY": 2, "TEST_ONCE": 4, "TEST_PERIODIC": 4}
    # One mapping from severity to log level, and the record names the event.
    levels = {(r.event_name, r.levelno) for r in caplog.records}
    assert levels == {("TEST_EVERY", logging.ERROR), ("TEST_PERIODIC", logging.WARNING),
                      ("TEST_ONCE", logging.ERROR)}
    # Only ground events reach the STATUSTEXT queue, with their severity.
    assert list(rep.queue) == [(Severity.CRITICAL, "lost gyro")] * 2 + [(Severity.WARNING, "slip 0"),
                                                                        (Severity.WARNING, "slip 3")]
