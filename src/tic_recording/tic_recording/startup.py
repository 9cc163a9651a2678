"""Parameter declaration and the main() of the recorder and replay nodes: every start-up error is
one line naming the parameter or file and what is allowed, exit code 2, no traceback.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import rclpy
import yaml
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException, ParameterException
from rclpy.executors import ExternalShutdownException

from .bag_reader import BagReadError
from .mcap_writer import RecordingError

EXIT_BAD_START = 2


def _allowed(default, descriptor: ParameterDescriptor) -> str:
    if isinstance(default, bool):
        return "true or false"
    if descriptor.floating_point_range:
        r = descriptor.floating_point_range[0]
        return f"a number from {r.from_value:g} to {r.to_value:g}"
    if descriptor.integer_range:
        r = descriptor.integer_range[0]
        return f"an integer from {r.from_value} to {r.to_value}"
    if isinstance(default, float):
        return "a number"
    if isinstance(default, int):
        return "an integer"
    if isinstance(default, list):
        return "a list of strings, e.g. \"['a', 'b']\""
    return "a string"


def declare(node, name: str, default, description: str, **ranges):
    """Declare a parameter with its description and range; a bad override -> ValueError naming it."""
    descriptor = ParameterDescriptor(description=description, **ranges)
    try:
        return node.declare_parameter(name, default, descriptor).value
    except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
        given = node._parameter_overrides.get(name)
        value = given.value if given is not None else "?"
        raise ValueError(f"parameter {name}={value!r} is invalid: must be {_allowed(default, descriptor)} "
                         f"({description})") from exc


def check_params_files(argv: list[str]) -> None:
    """Read every --params-file of a command line before rcl does (rcl logs its own multi-line
    error first); ValueError naming the file and the expected layout."""
    layout = "a YAML mapping '<node name or /**>: {ros__parameters: {name: value, ...}}'"
    for index, arg in enumerate(argv):
        if arg != "--params-file":
            continue
        if index + 1 >= len(argv):
            raise ValueError("--params-file needs a file name")
        path = Path(argv[index + 1])
        try:
            loaded = yaml.safe_load(path.read_text())
        except OSError as exc:
            raise ValueError(f"--params-file {path}: cannot be read ({exc.strerror})") from None
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f" at line {mark.line + 1}" if mark is not None else ""
            raise ValueError(f"--params-file {path}: not valid YAML{where}; expected {layout}") from None
        if not isinstance(loaded, dict) or not all(
                isinstance(v, dict) and isinstance(v.get("ros__parameters"), dict) for v in loaded.values()):
            raise ValueError(f"--params-file {path}: expected {layout}")
        for node_name, entry in loaded.items():
            _check_parameter_values(path, node_name, entry["ros__parameters"])


def _check_parameter_values(path: Path, prefix: str, values: dict) -> None:
    """What rcl's parser accepts: scalars, and lists whose items all have one scalar type."""
    for name, value in values.items():
        where = f"--params-file {path}: parameter {prefix}.{name}"
        if isinstance(value, dict):
            _check_parameter_values(path, f"{prefix}.{name}", value)
        elif isinstance(value, list):
            kinds = {type(v) for v in value}
            if not value or len(kinds) > 1 or not kinds <= {bool, int, float, str}:
                raise ValueError(f"{where}={value!r}: a list must be non-empty with items of one type "
                                 "(all booleans, integers, floats or strings)")
        elif value is None or not isinstance(value, bool | int | float | str):
            raise ValueError(f"{where} has no value or an unsupported one ({value!r}); give a boolean, integer, "
                             "float, string or a list of one of them")


def _one_line(error: BaseException) -> str:
    text = str(error).strip()
    if type(error).__name__ == "RCLError":
        # rcl appends ", at /project/src/..." source locations: keep what a user can act on.
        text = text.split(", at /")[0]
    return " ".join(text.split())


def run_node(program: str, make_node: Callable[[], object], spin: Callable[[object], None], args=None) -> int:
    """rclpy.init, build the node, spin; a start-up error is one line and exit code 2.

    SIGINT and SIGTERM (rclpy's signal handlers shut the context down) end the spin normally, and
    the node is destroyed, which closes an open recording.
    """
    node = None
    try:
        check_params_files(list(sys.argv if args is None else args))
        rclpy.init(args=args)
        node = make_node()
        spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (RecordingError, BagReadError, ValueError, OSError, ParameterException) as error:
        print(f"[{program}] ERROR: {_one_line(error)}", file=sys.stderr, flush=True)
        return EXIT_BAD_START
    except Exception as error:
        if type(error).__name__ != "RCLError":  # a bug: keep its traceback
            raise
        # rcl refused the command line, e.g. a malformed --params-file.
        print(f"[{program}] ERROR: cannot start: {_one_line(error)}", file=sys.stderr, flush=True)
        return EXIT_BAD_START
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
