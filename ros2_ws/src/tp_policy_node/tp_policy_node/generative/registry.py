"""The generative methods by name: the one place that knows every subclass of `GenerativeMethod` (base.py: none)."""

from __future__ import annotations

from tp_policy_node.generative.base import GenerativeMethod
from tp_policy_node.generative.cfm import ConditionalFlowMatching
from tp_policy_node.generative.ddpm import DDPM
from tp_policy_node.generative.temporal import TemporalInterpolant

METHODS: dict[str, type[GenerativeMethod]] = {"temporal": TemporalInterpolant, "cfm": ConditionalFlowMatching,
                                              "ddpm": DDPM}


def make_method(name: str, **params) -> GenerativeMethod:
    """Build a method by name ('temporal', 'cfm', 'ddpm') with its parameters (see each class)."""
    if name not in METHODS:
        raise ValueError(f"unknown generative method {name!r} (choose from {', '.join(METHODS)})")
    return METHODS[name](**params)
