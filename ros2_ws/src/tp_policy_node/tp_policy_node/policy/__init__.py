"""The policy: config dataclass, model, pre/post-processing and the inference object (LeRobot's split)."""
