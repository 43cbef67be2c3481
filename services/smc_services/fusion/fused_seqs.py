"""Which of one sensor's looks fusion has fused, by seq: every seq up to `floor`, and those
above it in `above`. A look comes more than once (each again with the next `repeats`
looks) and, over Zenoh, late: replayed from the vehicle's host after its datalink was
down, older than looks fused since. Each is fused once: a seq already here is a copy.

The record spans `span` seqs below the newest: a seq that far back that never came (lost
for good, or skipped at a sensor's restart) is given up, the floor moves above it, so
`above` never holds more than `span` seqs.
"""

from __future__ import annotations

from collections.abc import Iterator


class FusedSeqs:
    def __init__(self, span: int, floor: int = -1, above=()) -> None:
        if span < 1:
            raise ValueError(f"span: expected at least 1 seq, got {span}")
        self.span, self.floor = span, int(floor)
        self.above: set[int] = {int(q) for q in above if int(q) > self.floor}
        self._settle()

    def add(self, seq: int) -> bool:
        """Record seq as fused; False if it was already (a copy, or given up as too old)."""
        if seq in self:
            return False
        self.above.add(seq)
        self._settle()
        return True

    @property
    def newest(self) -> int:
        """The highest seq fused (-1: none)."""
        return max(self.above, default=self.floor)

    def __contains__(self, seq: int) -> bool:
        return seq <= self.floor or seq in self.above

    def __iter__(self) -> Iterator[int]:
        """Every seq it will not fuse again, from 0 (the first seq a sensor sends)."""
        yield from range(self.floor + 1)
        yield from sorted(self.above)

    def state(self) -> dict:
        """For a checkpoint (from_state restores it)."""
        return {"floor": self.floor, "above": sorted(self.above)}

    @classmethod
    def from_state(cls, span: int, d: dict) -> FusedSeqs:
        """The record of a checkpoint's state() (KeyError, TypeError or ValueError if that
        is not one)."""
        return cls(span, int(d["floor"]), [int(q) for q in d["above"]])

    def _settle(self) -> None:
        if self.above:
            newest = max(self.above)
            if newest - self.floor > self.span:  # the oldest missing ones: given up
                self.floor = newest - self.span
                self.above = {q for q in self.above if q > self.floor}
        while self.floor + 1 in self.above:  # contiguous from the floor: into it
            self.floor += 1
            self.above.discard(self.floor)
