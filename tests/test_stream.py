"""The streaming tap between a side's loop and its live streams (`common.runtime.stream`), with
streams that block and fail on purpose: the loop's side only appends, the queue stays bounded and
drops its oldest entries (counted), each stream takes its own ticks, a failing stream does not
stop the others. No clock: the blocked stream is held by an event, not by a sleep."""

from __future__ import annotations

import threading

import pytest

from common.runtime.stream import StreamTap, decimation

pytestmark = [pytest.mark.system, pytest.mark.timeout(30)]


class Recorder:
    name = "recorder"

    def __init__(self, every: int = 1, hold: threading.Event | None = None):
        self.every, self.hold = every, hold
        self.ticks: list[int] = []
        self.events: list[str] = []
        self.topics: list[str] = []
        self.entered = threading.Event()
        self.closed = False

    def tick(self, t_ns, rec):
        self.entered.set()
        if self.hold is not None:
            self.hold.wait(10)
        self.ticks.append(rec)

    def event(self, t_ns, kind, detail, t_s):
        self.events.append(kind)

    def stats(self, topic, schema, t_ns, rec):
        self.topics.append(topic)

    def summary(self):
        return {"ticks": len(self.ticks)}

    def close(self):
        self.closed = True


class Broken(Recorder):
    name = "broken"

    def tick(self, t_ns, rec):
        raise RuntimeError("socket gone")


def test_a_blocked_stream_leaves_the_queue_bounded_and_drops_the_oldest():
    hold = threading.Event()
    s = Recorder(hold=hold)
    tap = StreamTap([s], size=16, period_s=0.001)
    tap.tick(0, 0)
    assert s.entered.wait(10)           # the thread is inside the stream, held
    for n in range(1, 201):
        tap.tick(n, n)                  # the loop's side: appends only, never waits
    assert tap.queued_max == 16 and tap.dropped == 200 - 16
    hold.set()
    summary = tap.close()
    # the first tick, then the newest 16: the oldest were pushed out
    assert s.ticks == [0, *range(185, 201)]
    assert summary["dropped"] == 184 and summary["recorder"] == {"ticks": 17} and s.closed


def test_each_stream_takes_its_own_ticks_and_a_failing_one_stops_no_other():
    a, b, bad = Recorder(every=4), Recorder(every=6), Broken(every=2)
    tap = StreamTap([a, b, bad], size=1024, period_s=0.001)
    assert tap.every == 2               # the ticks any stream takes
    for n in range(48):
        tap.tick(n, n)
    tap.event(1, "coupled", "", 0.0)
    tap.stats("/master/loop", "teleop.LoopStats", 2, {"ticks": 1})
    summary = tap.close()
    assert a.ticks == list(range(0, 48, 4)) and b.ticks == list(range(0, 48, 6))
    assert a.events == b.events == ["coupled"] and a.topics == ["/master/loop"]
    assert summary["errors"]["Broken"] == {"count": 24, "first": "RuntimeError: socket gone"}
    assert summary["dropped"] == 0 and bad.closed


def test_decimation_rounds_to_whole_ticks():
    assert decimation(100.0, 0.001) == 10
    assert decimation(250.0, 0.001) == 4
    assert decimation(300.0, 0.001) == 3
    assert decimation(5000.0, 0.001) == 1       # never more often than the loop ticks
