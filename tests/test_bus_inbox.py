"""The Inbox: samples wait in Zenoh's own channel, get(timeout) blocks without polling, and the wake samples that
end a timed-out wait never reach the caller."""

from __future__ import annotations

import signal
import threading
import time

import pytest
import zenoh

from vptwin_rt.bus.session import Inbox, open_session


@pytest.fixture
def pair(tmp_path):
    endpoint = f"unixsock-stream/{tmp_path}/bus.sock"
    with open_session(listen=[endpoint]) as a, open_session(connect=[endpoint]) as b:
        yield a, b


def _publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                    reliability=zenoh.Reliability.RELIABLE)
    deadline = time.monotonic() + 10
    while not pub.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.01)
    return pub


def test_a_timed_out_get_returns_none_after_its_timeout_and_the_next_sample_still_arrives(pair):
    a, b = pair
    with Inbox(b, "t/in/**") as inbox:
        pub = _publisher(a, "t/in/x")
        for timeout in (0.05, 0.6):
            t = time.monotonic()
            assert inbox.get(timeout=timeout) is None  # a wake sample returned as data would fail here
            assert timeout <= time.monotonic() - t < timeout + 0.5
        pub.put(b"hello")
        sample = inbox.get(timeout=5)
        assert sample is not None and sample.payload.to_bytes() == b"hello"
        assert inbox.get(timeout=0.3) is None  # the wakes of the waits above were all discarded
        pub.undeclare()


def test_a_full_fifo_holds_the_publisher_back_and_loses_nothing(pair):
    a, b = pair
    with Inbox(b, "t/fifo", capacity=4) as inbox:
        pub = _publisher(a, "t/fifo")
        sender = threading.Thread(target=lambda: [pub.put(str(i).encode()) for i in range(60)])
        sender.start()
        time.sleep(0.5)  # the receiver is away: the channel fills and the publisher waits
        got = []
        while len(got) < 60:
            sample = inbox.get(timeout=10)
            assert sample is not None, f"only {len(got)} of 60 samples arrived"
            got.append(int(sample.payload.to_bytes()))
        sender.join(10)
        assert got == list(range(60))
        pub.undeclare()


def test_the_live_view_ring_keeps_the_newest_samples(pair):
    a, b = pair
    with Inbox(b, "t/ring", capacity=4, drop_oldest=True) as inbox:
        pub = _publisher(a, "t/ring")
        sender = threading.Thread(target=lambda: [pub.put(str(i).encode()) for i in range(40)], daemon=True)
        sender.start()
        sender.join(5)  # a channel that held the publisher back (a FIFO) would not let it finish
        time.sleep(0.5)
        got = []
        while (sample := inbox.get(timeout=0.3)) is not None:
            got.append(int(sample.payload.to_bytes()))
        assert got and got[-1] == 39 and len(got) <= 4 + 1  # the newest survive, the rest were dropped
        pub.undeclare()


def test_closing_an_inbox_whose_fifo_is_full_does_not_hang(pair):
    a, b = pair
    inbox = Inbox(b, "t/full", capacity=2)
    pub = _publisher(a, "t/full")
    threading.Thread(target=lambda: [pub.put(b"x") for _ in range(20)], daemon=True).start()
    time.sleep(0.3)
    closer = threading.Thread(target=inbox.close, daemon=True)
    closer.start()
    closer.join(5)
    assert not closer.is_alive(), "close() hung on a full channel"


def test_a_signal_interrupts_a_get_that_waits_for_ever(pair):
    _, b = pair

    def alarm(*_):
        raise TimeoutError("interrupted")

    previous = signal.signal(signal.SIGALRM, alarm)
    try:
        with Inbox(b, "t/quiet") as inbox:
            signal.setitimer(signal.ITIMER_REAL, 0.2)
            t = time.monotonic()
            with pytest.raises(TimeoutError):
                inbox.get(timeout=None)  # Zenoh's recv alone would hold the handler back until a sample came
            assert time.monotonic() - t < 1.0
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def test_an_inbox_never_sees_another_inboxs_wakes(pair):
    _, b = pair
    with Inbox(b, "t/w/**") as wide, Inbox(b, "t/w/x") as narrow:
        assert narrow.get(timeout=0.3) is None  # its wakes go to t/w/x, which the wide inbox covers
        assert wide.get(timeout=0.1) is None


def test_a_queryable_inbox_times_out_and_serves_a_query(pair):
    a, b = pair
    with Inbox(b, "t/q/svc", kind="queryable") as service:
        assert service.get(timeout=0.3) is None  # its own wake queries were dropped, not returned
        replies = a.get("t/q/svc", payload=b"ping", timeout=5)
        query = service.get(timeout=5)
        assert query is not None and query.payload.to_bytes() == b"ping"
        query.reply(query.key_expr, b"pong")
        query.drop()
        assert next(iter(replies)).ok.payload.to_bytes() == b"pong"
