"""The bounded inbox between the Zenoh threads and a service's loop (smc.runtime.mailbox):
bounded per key, oldest dropped first, keys served in turn, a flood of keys bounded too."""

from __future__ import annotations

import threading

import pytest

from smc.runtime.mailbox import Mailbox


def test_the_newest_wins_at_depth_one_and_what_it_replaced_is_counted():
    box = Mailbox(depth=1)
    assert box.put("a", 1) is True  # idle: the loop must be asked
    assert box.put("a", 2) is False and box.put("a", 3) is False
    batch, more = box.take()
    assert batch == [("a", 3)] and not more
    assert box.superseded == 2 and box.dropped == 0  # the policy, not a loss


def test_a_flood_on_one_key_cannot_starve_another():
    box = Mailbox(depth=8)
    for i in range(10_000):
        box.put("flood", i)
    box.put("vehicle/0/state", "real")
    batch, more = box.take(limit=2)
    assert [k for k, _ in batch] == ["flood", "vehicle/0/state"]  # in turn
    assert batch[0][1] == 10_000 - 8  # the oldest of the 8 the flood may keep
    assert box.dropped == 10_000 - 8 and more and len(box) == 7


def test_keys_are_bounded_too():
    box = Mailbox(depth=4, max_keys=3)
    for k in "abcde":
        box.put(k, k)
    assert len(box) == 3 and box.dropped == 2
    assert [k for k, _ in box.take()[0]] == ["a", "b", "c"]


def test_the_loop_is_asked_again_only_when_it_emptied_the_box():
    box = Mailbox(depth=4)
    assert box.put("a", 1)
    assert not box.put("b", 2)  # already asked
    batch, more = box.take(limit=1)
    assert batch == [("a", 1)] and more  # the loop re-posts itself
    assert not box.put("c", 3)
    box.take()
    assert box.put("d", 4)  # emptied: the next put asks again


def test_threads_put_while_the_loop_takes():
    box, got, asked = Mailbox(depth=100_000), [], []
    n = 20_000

    def producer(name):
        for i in range(n):
            if box.put(name, i):
                asked.append(1)

    threads = [threading.Thread(target=producer, args=(k,)) for k in ("x", "y")]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    while True:
        batch, more = box.take(limit=1000)
        got.extend(batch)
        if not more:
            break
    assert len(got) == 2 * n and box.dropped == 0
    assert [v for k, v in got if k == "x"] == list(range(n))  # per key, in order


def test_a_mailbox_holds_something():
    with pytest.raises(ValueError):
        Mailbox(depth=0)
