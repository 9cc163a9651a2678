"""The rollout executor's recording side: a bad record_dir stops it at start with one line naming
the parameter (in-process ROS, private Context)."""

import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.parameter import Parameter  # noqa: E402

from tic_bringup.executor_node import RolloutExecutor  # noqa: E402

pytestmark = pytest.mark.ros


def test_unwritable_record_dir_is_refused_at_start(ros_context, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    with pytest.raises(ValueError, match=r"parameter record_dir='.*a_file/runs' is invalid: .*Not a directory"):
        RolloutExecutor(context=ros_context.context,
                        parameter_overrides=[Parameter("record_dir", value=str(blocker / "runs"))])


def test_writable_record_dir_or_no_recording_starts(ros_context, tmp_path):
    for overrides in ([Parameter("record_dir", value=str(tmp_path / "runs"))],
                      [Parameter("record", value=False), Parameter("record_dir", value="/proc/none")]):
        node = RolloutExecutor(context=ros_context.context, parameter_overrides=overrides)
        node.destroy_node()
    assert (tmp_path / "runs").is_dir()


@pytest.mark.graph
def test_executable_with_unwritable_record_dir_exits_with_one_line(tmp_path):
    import subprocess

    from tic_bringup.cli import resolve_executable

    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    done = subprocess.run([str(resolve_executable("tic_bringup", "rollout_executor")), "--ros-args", "-p",
                           f"record_dir:={blocker}/runs"], capture_output=True, text=True, timeout=60)
    output = done.stdout + done.stderr
    assert done.returncode != 0 and "Traceback" not in output, output
    errors = [line for line in output.splitlines() if "error" in line.lower()]
    assert len(errors) == 1 and "record_dir=" in errors[0] and "a_file/runs" in errors[0], output


def test_a_recorder_thread_that_dies_is_reported_not_silent(ros_context):
    """The recorder's own executor thread (executor_node.RecorderSpinner): an exception in one of its
    callbacks ends the thread; the executor is told at once (a running rollout aborts at its next
    step) and a later rollout is refused, instead of recording nothing."""
    import time

    from std_msgs.msg import String

    from tic_bringup.executor_node import RecorderSpinner

    node = rclpy.create_node("recorder_spinner_probe", context=ros_context.context)
    failures = []

    def explode(message):
        raise RuntimeError(f"bad message {message.data!r}")

    node.create_subscription(String, "spinner_probe", explode, 10)
    publisher = node.create_publisher(String, "spinner_probe", 10)
    spinner = RecorderSpinner(node, poll=0.05, on_failure=failures.append).start()
    try:
        deadline = time.monotonic() + 20.0
        while spinner.alive and time.monotonic() < deadline:
            publisher.publish(String(data="x"))
            time.sleep(0.05)
        assert not spinner.alive, "the thread went on after its callback raised"
        assert isinstance(spinner.failure, RuntimeError) and "bad message 'x'" in str(spinner.failure)
        assert failures == [spinner.failure]
        with pytest.raises(RuntimeError, match="bad message"):
            spinner.stop()
    finally:
        node.destroy_node()
