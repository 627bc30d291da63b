"""Metrics of method.md: transport cost and straightness, static coupling cost, offline action error."""
