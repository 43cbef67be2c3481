"""A bounded inbox for one subscription (DESIGN.md, "Trust": bounded queues with a drop
policy). Samples wait per key, at most `depth` each, the oldest dropped first (for
depth 1: the newest wins); keys are served in turn, a few samples each, so a flood on one
key cannot starve another; at most `max_keys` keys wait at once (a flood of new keys
cannot grow it). At depth 1 a replaced sample is `superseded`, not `dropped`: only the
newest of that key was wanted. Thread-safe: the transport's threads put, the service's
loop takes."""

from __future__ import annotations

import threading
from collections import OrderedDict, deque


class Mailbox:
    def __init__(self, depth: int, max_keys: int = 1024) -> None:
        if depth < 1 or max_keys < 1:
            raise ValueError("a mailbox holds at least one sample of one key")
        self.depth, self.max_keys = depth, max_keys
        self.dropped = 0  # samples pushed out (or never let in) for want of room
        self.superseded = 0  # at depth 1: samples replaced by a newer one of their key
        self._pending: OrderedDict[str, deque] = OrderedDict()
        self._lock = threading.Lock()
        self._scheduled = False

    def put(self, key: str, data) -> bool:
        """Keep a sample; True if the loop must be asked to take (it was idle)."""
        with self._lock:
            q = self._pending.get(key)
            if q is None:
                if len(self._pending) >= self.max_keys:
                    self.dropped += 1
                    return False
                q = self._pending[key] = deque(maxlen=self.depth)
            elif len(q) == self.depth:
                if self.depth == 1:
                    self.superseded += 1  # the policy itself: only the newest matters
                else:
                    self.dropped += 1
            q.append(data)
            if self._scheduled:
                return False
            self._scheduled = True
            return True

    def take(self, limit: int = 64) -> tuple[list[tuple[str, object]], bool]:
        """Up to `limit` samples, the oldest of each key in turn, and whether more wait
        (if none do, the next put asks the loop again)."""
        out: list[tuple[str, object]] = []
        with self._lock:
            while self._pending and len(out) < limit:
                key, q = next(iter(self._pending.items()))
                out.append((key, q.popleft()))
                if q:
                    self._pending.move_to_end(key)  # the next key's turn
                else:
                    del self._pending[key]
            more = bool(self._pending)
            self._scheduled = more
        return out, more

    def __len__(self) -> int:
        with self._lock:
            return sum(len(q) for q in self._pending.values())
