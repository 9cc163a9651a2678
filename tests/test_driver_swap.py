"""Swapping sim_hand for hand_driver changes nothing for a subscriber.

The same probe (the conventions' QoS) is pointed first at sim_hand, then at hand_driver running
against the emulated firmware and FSR board on ptys. For the hand interface that downstream nodes
use (tactile, hand/state, hand/grasp_bounds published; hand/command subscribed; hand/reset_grasp
served) both must offer the same names, types and QoS, and the probe must receive the same kinds
of messages through the same code. sim/truth and the camera are simulator-only by design (on the
rig a separate camera driver publishes camera/*), so they are outside the compared set.
"""

import threading
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from tic_hand_driver import emulators as em  # noqa: E402
from tic_hand_driver import sim_node  # noqa: E402
from tic_hand_driver.driver_node import HandDriverNode  # noqa: E402
from tic_msgs.msg import GraspBounds, HandCommand, HandState, Tactile  # noqa: E402
from tic_msgs.srv import ResetGrasp  # noqa: E402

pytestmark = pytest.mark.ros

RELIABLE_10 = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10)
LATCHED_1 = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
HAND_PUBLISHED = {"/tactile": "tic_msgs/msg/Tactile", "/hand/state": "tic_msgs/msg/HandState",
                  "/hand/grasp_bounds": "tic_msgs/msg/GraspBounds"}
HAND_SUBSCRIBED = {"/hand/command": "tic_msgs/msg/HandCommand"}
HAND_SERVICES = {"/hand/reset_grasp": "tic_msgs/srv/ResetGrasp"}


class Subscriber:
    """A downstream node's view of the hand, written once and used against both implementations."""

    def __init__(self, ros, name="subscriber"):
        self.node = ros.add(rclpy.create_node(name, context=ros.context))
        self.lock = threading.Lock()
        self.got = {}
        for topic, kind, qos in (("tactile", Tactile, RELIABLE_10), ("hand/state", HandState, RELIABLE_10),
                                 ("hand/grasp_bounds", GraspBounds, LATCHED_1)):
            self.node.create_subscription(kind, topic, self._keep(topic), qos)
        self.command_pub = self.node.create_publisher(HandCommand, "hand/command", RELIABLE_10)
        self.reset_client = self.node.create_client(ResetGrasp, "hand/reset_grasp")

    def _keep(self, topic):
        def keep(msg):
            with self.lock:
                self.got.setdefault(topic, []).append(msg)
        return keep

    def last(self, topic):
        with self.lock:
            return self.got[topic][-1] if self.got.get(topic) else None

    def reset(self, confirmed=False, timeout=5.0):
        assert self.reset_client.wait_for_service(timeout_sec=timeout)
        request = ResetGrasp.Request()
        request.operator_confirmed = confirmed
        future = self.reset_client.call_async(request)
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        return future.result()

    def interface_of(self, node_name):
        """Names, types and QoS of what node_name offers, as discovery reports them."""
        pubs = dict(self.node.get_publisher_names_and_types_by_node(node_name, "/"))
        subs = dict(self.node.get_subscriber_names_and_types_by_node(node_name, "/"))
        srvs = dict(self.node.get_service_names_and_types_by_node(node_name, "/"))
        qos = {}
        for topic in HAND_PUBLISHED:
            infos = [i for i in self.node.get_publishers_info_by_topic(topic) if i.node_name == node_name]
            qos[topic] = [(i.qos_profile.reliability, i.qos_profile.durability) for i in infos]
        for topic in HAND_SUBSCRIBED:
            infos = [i for i in self.node.get_subscriptions_info_by_topic(topic) if i.node_name == node_name]
            qos[topic] = [(i.qos_profile.reliability, i.qos_profile.durability) for i in infos]
        return ({t: pubs.get(t, [None])[0] for t in HAND_PUBLISHED},
                {t: subs.get(t, [None])[0] for t in HAND_SUBSCRIBED},
                {t: srvs.get(t, [None])[0] for t in HAND_SERVICES}, qos)


def observe(ros, wait, node_name):
    """What the subscriber sees from the hand implementation called node_name."""
    sub = Subscriber(ros)
    assert wait(lambda: sub.last("hand/state") is not None and sub.last("hand/state").status == 0
                and sub.last("tactile") is not None, 8.0), f"{node_name}: no OK state / tactile"
    assert wait(lambda: all(v is not None for part in sub.interface_of(node_name)[:3] for v in part.values()),
                5.0), f"{node_name}: interface not discovered: {sub.interface_of(node_name)}"
    interface = sub.interface_of(node_name)
    response = sub.reset()
    assert response is not None and response.success, f"{node_name}: reset_grasp failed: {response}"
    late = Subscriber(ros, "late_subscriber")                 # latched bounds reach a late joiner
    assert wait(lambda: late.last("hand/grasp_bounds") is not None, 3.0), f"{node_name}: no latched bounds"
    bounds = late.last("hand/grasp_bounds")
    tactile, state = sub.last("tactile"), sub.last("hand/state")
    return {
        "interface": interface,
        "tactile_shape": (len(tactile.force), len(tactile.raw), len(tactile.valid)),
        "forces_finite": bool(np.all(np.isfinite(tactile.force))),
        "state_shape": (len(state.stroke), len(state.commanded_stroke)),
        "bounds_ordered": bool(np.all(np.array(bounds.lower) <= np.array(bounds.upper))),
        "bounds_in_unit": bool(np.all((np.array(bounds.lower) >= 0) & (np.array(bounds.upper) <= 1))),
        "grasp_stroke_len": len(response.grasp_stroke),
        "hold_is_the_reset_stroke": bool(np.allclose(bounds.hold, response.grasp_stroke, atol=1e-9)),
        # reset_grasp answers the hold stroke it returns to: past contact, inside the bounds
        "grasp_inside_bounds": bool(np.all((np.array(bounds.lower) < np.array(response.grasp_stroke))
                                           & (np.array(response.grasp_stroke) <= np.array(bounds.upper)))),
    }


def test_swapping_sim_for_driver_changes_nothing_for_a_subscriber(ros_context, wait, tmp_path):
    sim = ros_context.add(sim_node.SimHandNode(
        context=ros_context.context,
        parameter_overrides=[Parameter("camera_rate_hz", value=0.0), Parameter("seed", value=1)]))
    seen_sim = observe(ros_context, wait, "sim_hand")
    ros_context.executor.remove_node(sim)
    sim.destroy_node()

    # demo_moves=False: the fingers rest mid-travel, so the registered grasp is a meaningful one
    with em.ArtichokeEmulator(tmp_path / "ttyHAND", demo_moves=False) as firmware, \
            em.FsrBoardEmulator(tmp_path / "ttyFSR") as board:
        board.force[:] = [1.0, 1.5, 0.8]
        driver = ros_context.add(HandDriverNode(context=ros_context.context, parameter_overrides=[
            Parameter("hand_port", value=str(tmp_path / "ttyHAND")),
            Parameter("fsr_port", value=str(tmp_path / "ttyFSR")),
            Parameter("banner_timeout", value=1.0), Parameter("reply_timeout", value=3.0)]))
        try:
            seen_driver = observe(ros_context, wait, "hand_driver")
        finally:
            driver.close()
        assert firmware.research_on

    assert seen_driver == seen_sim
    published, subscribed, services, qos = seen_driver["interface"]
    assert published == HAND_PUBLISHED and subscribed == HAND_SUBSCRIBED and services == HAND_SERVICES
    assert qos["/hand/grasp_bounds"] == [(ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)]
    assert qos["/tactile"] == qos["/hand/state"] == qos["/hand/command"] == \
        [(ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)]
