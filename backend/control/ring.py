"""A single-writer ring of recent samples that readers copy without locks.

The control thread is the only writer: it stores the sample in its slot and *then* advances
``head_seq``. A reader takes ``head_seq`` once and copies slots; every slot carries its own
sequence number, so a slot overwritten under the reader's feet is seen (its seq is not the one
asked for) and dropped rather than returned out of order. Under the GIL a list-slot assignment
and an int attribute assignment are atomic, which is all this relies on.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar


class _HasSeq(Protocol):
    @property
    def seq(self) -> int: ...


T = TypeVar("T", bound=_HasSeq)


@dataclass(frozen=True)
class RingRead(Generic[T]):
    """Samples after the asked-for seq; ``gap`` counts requested samples already overwritten."""

    samples: list[T]
    gap: int
    head_seq: int
    oldest_seq: int


class SampleRing(Generic[T]):
    def __init__(self, capacity: int) -> None:
        if capacity < 2:
            raise ValueError("ring capacity must be at least 2")
        self.capacity = capacity
        self._slots: list[T | None] = [None] * capacity
        self.head_seq = -1  # seq of the newest sample; -1 when empty

    def append(self, sample: T) -> None:
        """Writer only. ``sample.seq`` must be ``head_seq + 1``."""
        self._slots[sample.seq % self.capacity] = sample
        self.head_seq = sample.seq

    def latest(self) -> T | None:
        head = self.head_seq
        if head < 0:
            return None
        sample = self._slots[head % self.capacity]
        return sample if sample is not None and sample.seq == head else None

    def read_since(self, since_seq: int, limit: int | None = None) -> RingRead[T]:
        """Samples with ``seq > since_seq``, oldest first, at most ``limit`` of them."""
        head = self.head_seq
        oldest = max(0, head - self.capacity + 1) if head >= 0 else 0
        first = since_seq + 1
        gap = 0
        if first < oldest:
            gap = oldest - first
            first = oldest
        last = head if limit is None else min(head, first + max(limit, 0) - 1)
        out: list[T] = []
        for seq in range(first, last + 1):
            sample = self._slots[seq % self.capacity]
            if sample is None or sample.seq != seq:
                gap += 1  # overwritten while we read
                continue
            out.append(sample)
        return RingRead(samples=out, gap=gap, head_seq=head, oldest_seq=oldest)
