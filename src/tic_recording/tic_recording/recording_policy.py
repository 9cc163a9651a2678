"""What a rollout recording keeps, so that a default rollout file stays within its size budget.

Pure (no rclpy). Why: a 640x480 rgb8 frame is 0.92 MB; at 30 Hz the camera alone writes
28 MB/s, so a 20 s rollout would be ~550 MB. The learner needs the yaw (object/state, recorded
in full) far more than the pixels, which are kept for inspection and for replay through the
tracker. So:

* non-image topics (tactile, states, commands, reactive state, truth) are never decimated;
* image topics (sensor_msgs/Image, CompressedImage) are kept at most once per `image_period`
  seconds each, and only while the file's size bound (bytes on disk plus the open chunk,
  uncompressed) stays below `max_bytes - reserve_bytes`; `reserve_bytes` is held back for the
  non-image topics, the metadata and the summary;
* `max_bytes = 0` switches the budget off and `image_period = 0` keeps every frame (a full
  recording for a tracker replay test, for instance).

Every decision is counted: received = written + decimated, per topic, and the counts go into
the file's end metadata, so a reader always knows what was left out on purpose.
"""

from __future__ import annotations

import dataclasses
import enum

IMAGE_TYPES = frozenset({"sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"})


class Admission(enum.Enum):
    """Why a received message was or was not written."""

    WRITTEN = "written"
    DECIMATED_RATE = "decimated_rate"  # an image inside image_period of the last kept one
    DECIMATED_BUDGET = "decimated_budget"  # an image that would break the file-size budget


@dataclasses.dataclass(frozen=True)
class BudgetOptions:
    max_bytes: int = 5_000_000  # [bytes] file-size budget of one rollout; 0 = no budget
    reserve_bytes: int = 1_000_000  # [bytes] held back from images for everything else
    image_period: float = 1.0  # [s] at most one image per topic per period; 0 = every image

    def __post_init__(self):
        if self.max_bytes < 0:
            raise ValueError(f"max_bytes must be >= 0 (0 = unlimited), got {self.max_bytes}")
        if self.max_bytes and not 0 <= self.reserve_bytes < self.max_bytes:
            raise ValueError(
                f"reserve_bytes must be in [0, max_bytes={self.max_bytes}), got {self.reserve_bytes}"
            )
        if self.image_period < 0:
            raise ValueError(f"image_period must be >= 0 s, got {self.image_period}")


class ImageBudget:
    """Decides, message by message, whether to write it (see the module docstring)."""

    def __init__(self, options: BudgetOptions, image_topics: set[str]):
        self.options = options
        self.image_topics = set(image_topics)
        self._last_kept_ns: dict[str, int] = {}

    def admit(self, topic: str, log_time_ns: int, size: int, file_bytes: int) -> Admission:
        """file_bytes: current upper bound of the file's size (on disk + open chunk)."""
        if topic not in self.image_topics:
            return Admission.WRITTEN
        period_ns = int(self.options.image_period * 1e9)
        last = self._last_kept_ns.get(topic)
        if last is not None and log_time_ns - last < period_ns:
            return Admission.DECIMATED_RATE
        budget = self.options.max_bytes
        if budget and file_bytes + size > budget - self.options.reserve_bytes:
            return Admission.DECIMATED_BUDGET
        self._last_kept_ns[topic] = log_time_ns
        return Admission.WRITTEN
