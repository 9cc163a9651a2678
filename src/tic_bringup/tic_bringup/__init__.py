"""Orchestration of the TIC hand graph: command line, rollout executor, experiment runner."""
