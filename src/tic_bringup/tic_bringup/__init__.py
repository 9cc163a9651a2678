"""The TIC hand graph: launch, command line, rollout executor, learner node, the episodic learning loop."""
