"""What the replayer publishes, where and when (pure: no rclpy).

A bag's messages keep their recorded spacing: message i, logged at t_i, is due at

    wall_i = wall_0 + (t_i - t_first - start_offset) / rate

where t_first is the bag's first log time and only messages with t_i - t_first >= start_offset
are played. Topic selection happens before the offset (so the offset is bag time, not the time of
the first selected message), and remapping renames topics on the way out.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping, Sequence


def parse_remaps(entries: Iterable[str]) -> dict[str, str]:
    """['/a:=/b', 'tactile:=replay/tactile'] -> {'/a': '/b', '/tactile': 'replay/tactile'}."""
    remaps: dict[str, str] = {}
    for entry in entries:
        if not entry:
            continue
        if ":=" not in entry:
            raise ValueError(f"remap {entry!r} is not of the form 'from:=to' (e.g. 'tactile:=replay/tactile')")
        source, target = (part.strip() for part in entry.split(":=", 1))
        if not source or not target:
            raise ValueError(f"remap {entry!r} has an empty side; write 'from:=to'")
        remaps["/" + source.lstrip("/")] = target
    return remaps


@dataclasses.dataclass(frozen=True)
class ScheduledMessage:
    due: float  # [s] after the replay starts (wall time)
    log_time_ns: int  # recorded receive time (drives /clock when the replayer publishes it)
    topic: str  # output topic (after remapping)
    source_topic: str  # topic in the bag
    data: bytes


def plan_replay(
    messages: Sequence[tuple[int, str, bytes]],
    *,
    rate: float = 1.0,
    start_offset: float = 0.0,
    topics: Iterable[str] | None = None,
    remaps: Mapping[str, str] | None = None,
) -> list[ScheduledMessage]:
    """messages: (log_time_ns, topic, data) sorted by log time (Bag.messages_in_log_order)."""
    if not rate > 0:
        raise ValueError(f"rate must be > 0 (1 = recorded speed, 2 = twice as fast), got {rate}")
    if start_offset < 0:
        raise ValueError(f"start_offset must be >= 0 s, got {start_offset}")
    selected = None if topics is None else {"/" + t.lstrip("/") for t in topics}
    remaps = dict(remaps or {})
    if not messages:
        return []
    first_ns = messages[0][0]
    plan = []
    for log_time_ns, topic, data in messages:
        bag_time = (log_time_ns - first_ns) * 1e-9
        if bag_time < start_offset - 1e-12:
            continue
        if selected is not None and "/" + topic.lstrip("/") not in selected:
            continue
        target = remaps.get("/" + topic.lstrip("/"), topic)
        plan.append(ScheduledMessage((bag_time - start_offset) / rate, log_time_ns, target, topic, data))
    return plan
