"""Closed-loop evaluation: policy core + bridge core + simulated cell in lockstep (tools/evaluate.py)."""
