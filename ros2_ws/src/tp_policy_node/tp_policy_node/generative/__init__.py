"""Generative methods behind one interface: Temporal Policy (stochastic interpolant), CFM, DDPM/DDIM."""

from tp_policy_node.generative.base import GenerativeMethod, SampleResult, make_method

__all__ = ["GenerativeMethod", "SampleResult", "make_method"]
