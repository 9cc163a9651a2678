"""`watch`: what the graph's topics carry, for bring-up on a set-up without ros2cli (the wheel set-up).

    ./tic run tic_bringup watch [topic ...] [--seconds 5]      (default topics: hand/state tactile)

Subscribes for --seconds to each topic named (of the graph's own, below), then prints one line per
topic: messages received, their rate, and the last message in words (hand/state's status and strokes,
tactile's forces and the channels not valid, object/state's yaw, its sigma and height, reactive/state's
status, slip coefficient and reaction). Exit 0 when every topic received at least one message and, for
hand/state, the last status is OK; 1 otherwise, naming the topic and the node that publishes it.

The same check as `ros2 topic hz` / `ros2 topic echo --once` on an apt install of Jazzy; the bring-up
guide (docs/hardware.md, "Bring-up, step by step") uses it. The formatting is pure (describe, rate);
the node only collects.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field

from tic_msgs.msg import HandCommand, HandState, ObjectState, ReactiveState, Tactile

# topic -> (type, the node that publishes it in the graph)
TOPICS = {
    "hand/state": (HandState, "hand_driver or sim_hand"),
    "tactile": (Tactile, "hand_driver or sim_hand"),
    "hand/command": (HandCommand, "reactive_node (or the hand node with reflex_in_process)"),
    "object/state": (ObjectState, "tracker"),
    "reactive/state": (ReactiveState, "reactive_node (or the hand node with reflex_in_process)"),
}
HAND_STATUS = {HandState.STATUS_OK: "OK", HandState.STATUS_STALE: "STALE",
               HandState.STATUS_DISCONNECTED: "DISCONNECTED", HandState.STATUS_FAULT: "FAULT",
               HandState.STATUS_CLOCK_FAULT: "CLOCK_FAULT"}
REACTIVE_STATUS = {ReactiveState.STATUS_OK: "OK", ReactiveState.STATUS_STALE_TACTILE: "STALE_TACTILE",
                   ReactiveState.STATUS_STALE_POLICY: "STALE_POLICY", ReactiveState.STATUS_REJECTED: "REJECTED",
                   ReactiveState.STATUS_NO_BOUNDS: "NO_BOUNDS"}


def _numbers(values, digits: int = 3) -> str:
    return "[" + ", ".join(f"{float(v):.{digits}f}" for v in values) + "]"


def describe(message) -> str:
    """The message in words (one line)."""
    if isinstance(message, HandState):
        status = HAND_STATUS.get(message.status, f"status {message.status}")
        text = f"status {status}, stroke {_numbers(message.stroke)}, commanded {_numbers(message.commanded_stroke)}"
        return text + (f" ({message.message})" if message.message else "")
    if isinstance(message, Tactile):
        bad = [i for i, ok in enumerate(message.valid) if not ok]
        return (f"force {_numbers(message.force, 2)} N, raw {[int(r) for r in message.raw]}"
                + (f", channels {bad} not valid" if bad else ""))
    if isinstance(message, ObjectState):
        if not message.detected:
            return "not detected"
        return (f"yaw {math.degrees(message.yaw):.1f} deg (sigma {math.degrees(message.yaw_std):.2f}), "
                f"height {1000.0 * message.height:.1f} mm, quality {message.quality:.2f}")
    if isinstance(message, ReactiveState):
        status = REACTIVE_STATUS.get(message.status, f"status {message.status}")
        return (f"status {status}, alpha_slip {message.alpha_slip:.3f} (desired {message.alpha_des:.3f}), "
                f"E_r {message.energy:.3f}{', REACTION' if message.reaction else ''}, u {_numbers(message.u)}")
    if isinstance(message, HandCommand):
        return f"stroke {_numbers(message.stroke)}"
    return str(message)


@dataclass
class Seen:
    """What one topic delivered: arrival times (monotonic) and the last message."""
    times: list[float] = field(default_factory=list)
    last: object = None

    def rate(self) -> float:
        """[Hz] over the arrivals (nan with fewer than two)."""
        if len(self.times) < 2 or self.times[-1] <= self.times[0]:
            return math.nan
        return (len(self.times) - 1) / (self.times[-1] - self.times[0])


def report(topic: str, seen: Seen, seconds: float) -> tuple[bool, str]:
    """(ok, line) for one topic after `seconds` of listening."""
    _, publisher = TOPICS[topic]
    if seen.last is None:
        return False, f"{topic}: no message in {seconds:g} s: is {publisher} running on this ROS_DOMAIN_ID?"
    rate = seen.rate()
    line = f"{topic}: {len(seen.times)} messages, {rate:.1f} Hz; last: {describe(seen.last)}"
    if isinstance(seen.last, HandState) and seen.last.status != HandState.STATUS_OK:
        return False, line + " -- not OK (docs/hardware.md, 'What goes wrong')"
    return True, line


def parse(argv):
    parser = argparse.ArgumentParser(prog="watch", description=__doc__.split("\n\n")[0])
    parser.add_argument("topics", nargs="*", default=["hand/state", "tactile"],
                        help=f"topics to watch, of: {', '.join(TOPICS)}")
    parser.add_argument("--seconds", type=float, default=5.0, help="how long to listen [s], 0.5-600")
    args = parser.parse_args(argv)
    unknown = [t for t in args.topics if t.strip("/") not in TOPICS]
    if unknown:
        parser.error(f"unknown topic(s) {unknown}: watch knows {', '.join(TOPICS)}")
    if not 0.5 <= args.seconds <= 600.0:
        parser.error(f"--seconds {args.seconds}: give 0.5-600")
    args.topics = [t.strip("/") for t in args.topics]
    return args


def main(argv=None) -> int:
    from rclpy.node import Node
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.utilities import remove_ros_args

    from tic_common.node_main import run_node

    args = parse(remove_ros_args(sys.argv)[1:] if argv is None else list(argv))
    # best effort matches the graph's reliable publishers and asks nothing of them
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.BEST_EFFORT)

    class Watcher(Node):
        def __init__(self):
            super().__init__("watch")
            self.seen = {topic: Seen() for topic in args.topics}
            for topic in args.topics:
                self.create_subscription(TOPICS[topic][0], topic, self._keep(topic), qos)

        def _keep(self, topic):
            def callback(message):
                seen = self.seen[topic]
                seen.times.append(time.monotonic())
                seen.last = message
            return callback

    def body(node):
        import rclpy

        deadline = time.monotonic() + args.seconds
        while time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=min(0.1, max(0.0, deadline - time.monotonic())))
        ok = True
        for topic in args.topics:
            good, line = report(topic, node.seen[topic], args.seconds)
            ok &= good
            print(line, flush=True)
        return 0 if ok else 1

    return run_node("watch", Watcher, body)


if __name__ == "__main__":
    sys.exit(main())
