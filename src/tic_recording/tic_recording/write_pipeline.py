"""The recorder's accounting and its writer thread (pure: no rclpy).

Why a writer thread: serialising a message into a chunk is cheap, but closing a chunk (zstd over
256 KiB) and writing it to disk take milliseconds, and on the subscription thread they delayed the
middleware's queues by seconds under CPU load (issue 14: messages overwritten in the reader's queue,
log times 2 s out of order). The subscription callback now only counts and enqueues; one thread
owns the BagWriter.

Three counts make every message accounted for, per topic:

* `SequenceTracker`: the middleware numbers each publisher's messages (MessageInfo's
  publication_sequence_number); a jump from n to n + k + 1 means k messages were published and
  never reached the recorder (overwritten in a queue, lost in transport). rclpy does not hand over
  the publisher's GID, so the numbers are only comparable with one publisher per topic; with more,
  the check is reported as unavailable instead of guessed.
* `BackgroundWriter.dropped`: messages that reached the recorder but found the in-memory queue at
  its byte budget (the disk or the writer thread is too slow); never silent.
* decimation (recording_policy) is counted by the recorder.

Order: messages are written in order of their middleware receive time. The executor takes the
topics' queues in turn, so the callback sees them out of receive order across topics (each topic's
own messages arrive in order). A queued message is written once every topic that is streaming
has delivered a message received at or after it (a watermark: nothing earlier can still come), or
once it has waited `reorder_window` seconds. A message that still arrives behind what was written
(a topic stalled longer than the window) gets log time = the last written one, so the file's log
times never go backwards, and is counted in `adjusted`.
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools
import threading
import time
from collections.abc import Callable

from .mcap_writer import BagWriter, RecordingStorageError


class SequenceCheck:
    """Outcome of the sequence-number check of one topic (strings go into the file's metadata)."""

    OK = "ok"
    MULTIPLE_PUBLISHERS = "unavailable: more than one publisher (sequence numbers interleave)"
    NO_SEQUENCE_NUMBERS = "unavailable: the middleware gives no publication sequence numbers"


class SequenceTracker:
    """Per-topic publication sequence numbers; gaps are messages lost before the recorder.

    `observe` is called for every message the recorder's subscription delivers, recording or not,
    so that the first message of a recording is compared with the last one before it (a loss
    across the start is counted, erring on the side of counting).
    """

    def __init__(self):
        self.last: dict[str, int] = {}

    def observe(self, topic: str, sequence: int | None) -> tuple[int, bool]:
        """(messages missing right before this one, whether the sequence restarted)."""
        if sequence is None:
            return 0, False
        previous = self.last.get(topic)
        self.last[topic] = sequence
        if previous is None:
            return 0, False
        if sequence <= previous:
            # A restarted publisher (new numbering) or a second publisher: no gap can be known.
            return 0, True
        return sequence - previous - 1, False


@dataclasses.dataclass(order=True)
class _Item:
    receive_ns: int
    order: int
    topic: str = dataclasses.field(compare=False)
    data: bytes = dataclasses.field(compare=False)
    publish_ns: int = dataclasses.field(compare=False)
    queued_at: float = dataclasses.field(compare=False)  # [s] monotonic


class BackgroundWriter:
    """Owns a BagWriter on its own thread; submit() never blocks on compression or disk.

    memory_budget: [bytes] of message data held in memory (queue and reorder buffer) at most; a
        message that would exceed it is dropped and counted in `dropped` (per topic).
    reorder_window: [s] a message waits at most this long for the streaming topics to pass its
        receive time (see the module docstring); also how long a topic counts as streaming after
        its last delivery.
    on_error: called (from the writer thread) with the RecordingStorageError of a failed write.
    clock: monotonic clock [s] (tests).
    """

    def __init__(self, writer: BagWriter, *, memory_budget: int, reorder_window: float,
                 on_error: Callable[[RecordingStorageError], None] | None = None,
                 clock: Callable[[], float] = time.monotonic):
        if memory_budget < 1:
            raise ValueError(f"memory_budget must be >= 1 byte, got {memory_budget}")
        if reorder_window < 0:
            raise ValueError(f"reorder_window must be >= 0 s, got {reorder_window}")
        self.writer = writer
        self.memory_budget = int(memory_budget)
        self.window = float(reorder_window)
        self._on_error = on_error
        self._clock = clock
        self._latest_receive: dict[str, int] = {}  # per topic, the newest receive time delivered
        self._last_delivery: dict[str, float] = {}  # per topic, monotonic time of that delivery
        self._heap: list[_Item] = []
        self._order = itertools.count()
        self._cv = threading.Condition()
        self._closing = False
        self.bytes_held = 0
        self.peak_bytes = 0
        self.dropped: dict[str, int] = {}
        self.adjusted: dict[str, int] = {}
        self.max_adjustment_ns = 0
        self.last_log_ns = 0
        self.failure: RecordingStorageError | None = None
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()

    def delivered(self, topic: str, receive_ns: int) -> None:
        """Note a delivery that is not queued (a decimated image): it still moves the watermark."""
        with self._cv:
            self._note(topic, receive_ns)
            self._cv.notify()

    def _note(self, topic: str, receive_ns: int) -> None:
        self._latest_receive[topic] = max(self._latest_receive.get(topic, 0), int(receive_ns))
        self._last_delivery[topic] = self._clock()

    def submit(self, topic: str, data: bytes, receive_ns: int, publish_ns: int) -> bool:
        """Queue one message; False when it was dropped (budget hit, writer failed or closed)."""
        size = len(data)
        with self._cv:
            self._note(topic, receive_ns)
            if self._closing or self.failure is not None or self.bytes_held + size > self.memory_budget:
                self.dropped[topic] = self.dropped.get(topic, 0) + 1
                return False
            heapq.heappush(self._heap, _Item(int(receive_ns), next(self._order), topic, data, int(publish_ns),
                                             self._clock()))
            self.bytes_held += size
            self.peak_bytes = max(self.peak_bytes, self.bytes_held)
            self._cv.notify()
        return True

    def _watermark(self, now: float) -> float:
        """Receive time up to which every streaming topic has delivered (inf: none streaming)."""
        streaming = [self._latest_receive[t] for t, last in self._last_delivery.items() if now - last < self.window]
        return min(streaming) if streaming else float("inf")

    def _due(self, now: float) -> list[_Item]:
        """Items that can be written in order (all of them when closing); called with the lock held."""
        out = []
        watermark = self._watermark(now)
        while self._heap and (self._closing or self._heap[0].receive_ns <= watermark
                              or now - self._heap[0].queued_at >= self.window):
            item = heapq.heappop(self._heap)
            self.bytes_held -= len(item.data)
            out.append(item)
        return out

    def _run(self) -> None:
        # Wake at least this often to close old chunks (max_chunk_age) and release due messages.
        tick = 0.02
        while True:
            with self._cv:
                if not self._closing:
                    self._cv.wait(tick)
                batch = self._due(self._clock())
                finished = self._closing and not self._heap
            try:
                if self.failure is None:
                    for item in batch:
                        self._write(item)
                    self.writer.flush_if_older()
            except RecordingStorageError as error:
                with self._cv:
                    self.failure = error
                    # What is still queued cannot be written: count it, never lose it silently.
                    for item in self._heap:
                        self.dropped[item.topic] = self.dropped.get(item.topic, 0) + 1
                    self._heap.clear()
                    self.bytes_held = 0
                if self._on_error is not None:
                    self._on_error(error)
            if finished:
                return

    def _write(self, item: _Item) -> None:
        log_ns = item.receive_ns
        if log_ns < self.last_log_ns:
            # Delivered later than the reorder window: keep file order monotonic, say so.
            self.adjusted[item.topic] = self.adjusted.get(item.topic, 0) + 1
            self.max_adjustment_ns = max(self.max_adjustment_ns, self.last_log_ns - log_ns)
            log_ns = self.last_log_ns
        self.writer.write(item.topic, item.data, log_ns, item.publish_ns)
        self.last_log_ns = log_ns

    def finish(self, timeout: float | None = None) -> None:
        """Write everything submitted so far, stop the thread; the BagWriter stays open."""
        with self._cv:
            self._closing = True
            self._cv.notify()
        self._thread.join(timeout)
        if self._thread.is_alive():
            raise RuntimeError(f"the MCAP writer thread did not finish within {timeout} s")
