"""Lanes: a bounded line refused past its capacity, and the line taken in turns by client."""

from __future__ import annotations

import threading

import pytest

from server.clients import acting_for, current_client
from server.lanes import Busy, Lane


def test_a_full_lane_refuses_at_once_and_takes_again_once_a_job_is_done() -> None:
    lane, release = Lane("tests", 1, 1), threading.Event()
    running = lane.submit(release.wait, 30)
    waiting = lane.submit(lambda: "second")
    assert running is not None and waiting is not None
    assert lane.submit(lambda: "third") is None
    assert "busy: 2 tests in hand already; try again in 1 s" in str(lane.busy())
    release.set()
    assert waiting.result(30) == "second"
    later = lane.submit(lambda: "later")
    assert later is not None and later.result(30) == "later"
    lane.shutdown()


def test_one_clients_many_jobs_do_not_queue_anothers_behind_them() -> None:
    """One thread: a client with three jobs and one with one, sent after them, take turns."""
    lane, release, order = Lane("tests", 1, 8), threading.Event(), []

    def job(name: str, block: bool = False) -> str:
        if block:
            release.wait(30)
        order.append((name, current_client()))
        return name

    with acting_for("zenoh:a"):
        futures = [lane.submit(job, "a1", True), lane.submit(job, "a2"), lane.submit(job, "a3")]
    with acting_for("zenoh:b"):
        futures.append(lane.submit(job, "b1"))
    assert current_client() is None
    release.set()
    assert [f.result(30) for f in futures if f is not None] == ["a1", "a2", "a3", "b1"]
    assert [name for name, _ in order] == ["a1", "a2", "b1", "a3"]  # a2 was a's turn, then b's, then a's
    lane.shutdown()


def test_shutdown_cancels_the_jobs_in_line_and_frees_their_room() -> None:
    lane, release = Lane("tests", 1, 2), threading.Event()
    running = lane.submit(release.wait, 30)
    waiting = [lane.submit(lambda: "never") for _ in range(2)]
    lane.shutdown(wait=False, cancel_futures=True)
    release.set()
    assert running is not None and running.result(30) is True
    for future in waiting:
        assert future is not None and future.cancelled()
    with pytest.raises(RuntimeError):
        lane.submit(lambda: "after")


def test_busy_is_a_503_that_says_when_to_retry() -> None:
    busy = Lane("tests", 1, 0).busy()
    assert isinstance(busy, Busy) and busy.status == 503 and busy.retry_after_s == 1
