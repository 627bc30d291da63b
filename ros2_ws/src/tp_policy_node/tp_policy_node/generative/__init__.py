"""Generative methods behind one interface: Temporal Policy (stochastic interpolant), CFM, DDPM/DDIM."""

from tp_policy_node.generative.base import GenerativeMethod, SampleResult
from tp_policy_node.generative.registry import METHODS, make_method

__all__ = ["METHODS", "GenerativeMethod", "SampleResult", "make_method"]
