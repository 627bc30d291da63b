"""Metrics of method.md: transport cost and straightness, static coupling cost, offline action error; and the
keypoint probe (what a camera encoder sees of the scene)."""
