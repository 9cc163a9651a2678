"""launch.ros_args: every parameter value reaches the node as it was given, read back by rcl itself
(a private context parsing the same arguments a started node gets)."""

import pytest

from tic_bringup.launch import ros_args

VALUES = ["", "true", "1.5", "null", "a: b", "it's", "/dev/serial/by-id/usb-hand", "#not a comment", "~", "[1]",
          3, 2.5, True, False, [1.0, 2.0], ["x", "y"]]


@pytest.mark.parametrize("value", VALUES, ids=[repr(v) for v in VALUES])
def test_a_parameter_reaches_the_node_as_given(value):
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(args=["node", *ros_args({"p": value})], context=context)
    try:
        node = rclpy.create_node("node", context=context, automatically_declare_parameters_from_overrides=True)
        got = node.get_parameter("p").value
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    expected = list(value) if isinstance(value, list) else value
    assert got == expected and type(got) is type(expected), (value, got)
