"""Parameter declaration of the tic_bringup nodes: tic_common.parameters.declare with the range given
as lo, hi (one description, one range, one error format for every node of the project)."""

from __future__ import annotations

from tic_common.parameters import declare as _declare


def declare(node, name: str, default, description: str, lo=None, hi=None):
    """Declare `name` with its description and, given lo/hi, a range rclpy enforces; return its value."""
    return _declare(node, name, default, description, None if lo is None else (lo, hi))
