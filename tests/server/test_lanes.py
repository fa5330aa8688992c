"""Lanes: a bounded line refused past its capacity, the line taken in turns by client, and a cap
on what one client runs at once (in a lane, and on a real service's policy threads)."""

from __future__ import annotations

import concurrent.futures as cf
import threading
import time

import msgspec
import pytest

from server.clients import acting_for, current_client
from server.lanes import Busy, Lane
from server.messages import GoalPoint, PlanProgress, PlanRequest, StartPose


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


def test_a_capped_clients_second_job_waits_for_its_first_while_anothers_starts() -> None:
    """Two threads, one job per client at a time: a's second job does not take the free thread, b's does."""
    lane = Lane("tests", 2, 8, per_client=1)
    a_started, a_release, b_started, b_release = (threading.Event() for _ in range(4))

    def hold(started: threading.Event, release: threading.Event) -> str:
        started.set()
        release.wait(30)
        return current_client() or "nobody"

    with acting_for("zenoh:a"):
        a1 = lane.submit(hold, a_started, a_release)
        assert a_started.wait(30)
        a2 = lane.submit(lambda: "a2")
    with acting_for("zenoh:b"):
        b1 = lane.submit(hold, b_started, b_release)
    assert a1 is not None and a2 is not None and b1 is not None
    assert b_started.wait(30), "b's job did not start on the thread a's second job was kept off"
    assert (lane.running("zenoh:a"), lane.waiting("zenoh:a"), lane.running("zenoh:b")) == (1, 1, 1)
    b_release.set()
    assert b1.result(30) == "nobody"  # the lane's threads act for no client themselves
    assert not a2.done() and lane.waiting("zenoh:a") == 1  # b's end does not uncap a
    a_release.set()
    assert a2.result(30) == "a2" and a1.result(30) == "nobody"
    lane.shutdown()
    assert lane.running("zenoh:a") == lane.running("zenoh:b") == 0


def test_work_of_no_client_is_never_capped() -> None:
    """Two threads, cap 1: two jobs of nobody (a flight's plans, the warm-up) run at once."""
    lane, together = Lane("tests", 2, 0, per_client=1), threading.Barrier(2)
    futures = [lane.submit(together.wait, 30) for _ in range(2)]
    assert sorted(f.result(30) for f in futures if f is not None) == [0, 1]
    lane.shutdown()


def test_a_cancelled_job_in_a_capped_line_does_not_hold_the_next() -> None:
    lane, release = Lane("tests", 1, 8, per_client=1), threading.Event()
    with acting_for("zenoh:a"):
        first = lane.submit(release.wait, 30)
        cancelled, third = lane.submit(lambda: "never"), lane.submit(lambda: "third")
    assert first is not None and cancelled is not None and third is not None
    assert cancelled.cancel()
    release.set()
    assert third.result(30) == "third" and cancelled.cancelled()
    lane.shutdown()


def test_a_clients_second_plan_waits_for_its_first_while_another_clients_plan_is_served(service) -> None:
    """A real service with 2 policy threads (the cap is then 1): client a's first rollout is held on
    its thread (in its progress callback), its second waits in line, b's is planned meanwhile."""
    runner = service.runner
    assert runner.plans_per_client == 1
    held, release = threading.Event(), threading.Event()

    def hold(_progress: PlanProgress) -> None:
        held.set()
        release.wait(60)

    request = PlanRequest("ours", StartPose(10.0, 110.0), GoalPoint(110.0, 110.0), timeout_s=60.0)
    with cf.ThreadPoolExecutor(2) as pool:
        first = pool.submit(service.plan, msgspec.structs.replace(request, request_id="a-first"), None, hold, "zenoh:a")
        assert held.wait(60), "a's first rollout did not start"
        second = pool.submit(service.plan, request, None, None, "zenoh:a")
        deadline = time.monotonic() + 30.0
        while runner.waiting_plans("zenoh:a") == 0 and time.monotonic() < deadline and not second.done():
            time.sleep(0.02)
        assert (runner.running_plans("zenoh:a"), runner.waiting_plans("zenoh:a")) == (1, 1)
        other = service.plan(request, client="zenoh:b")
        assert other.planner == "ours" and not second.done()
        assert (runner.running_plans("zenoh:a"), runner.waiting_plans("zenoh:a")) == (1, 1)
        release.set()
        assert first.result(60).request_id == "a-first" and second.result(60).planner == "ours"
    assert runner.running_plans("zenoh:a") == runner.running_plans("zenoh:b") == 0
