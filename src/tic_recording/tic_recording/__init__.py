"""Rollout recording and replay: MCAP in rosbag2's layout, the recorder and replay nodes, a numpy bag reader."""
