"""main() of the recorder and replay nodes: tic_common's run_node with the recording tools' own
errors and exit code 2 for a bad start (a bad parameter, bag or output folder: one line naming it).
"""

from __future__ import annotations

from collections.abc import Callable

from tic_common.node_main import run_node as _run_node

from .bag_reader import BagReadError
from .mcap_writer import RecordingError

EXIT_BAD_START = 2


def run_node(program: str, make_node: Callable[[], object], spin: Callable[[object], None], args=None,
             rclpy_signal_handlers: bool = True) -> int:
    """rclpy.init, build the node, spin; a start-up error is one line and exit code 2. SIGINT and
    SIGTERM end the spin, and the node is destroyed, which closes an open recording (the recorder
    drains its subscriptions first: rclpy_signal_handlers=False and tic_common's spin_until_signal)."""
    def body(node) -> int:
        spin(node)
        return 0

    return _run_node(program, make_node, body, args=args, errors=(RecordingError, BagReadError),
                     bad_input_code=EXIT_BAD_START, rclpy_signal_handlers=rclpy_signal_handlers)
