"""The policy tick's time budget: is one inference slower than the tick period, and which NFE would fit.

A tick that takes longer than 1 / rate_hz delays the next one: chunks come slower than the rate, age, and the
bridge holds the arm on a stale chunk. The inference time is the encoder (once per tick) plus one network
evaluation per integration step, so the measured split gives the largest NFE that fits the period.
"""

from __future__ import annotations

import math


def nfe_that_fits(budget_s: float, encode_s: float, step_s: float, margin: float = 0.8) -> int:
    """The largest NFE whose inference (encoder + NFE steps) takes at most `margin` of the budget (0: none)."""
    usable = margin * budget_s - encode_s
    if step_s <= 0:
        return 0 if usable <= 0 else 10**6
    return max(0, math.floor(usable / step_s))


def tick_budget_problem(compute_s: float, encode_s: float, nfe: int, rate_hz: float) -> str | None:
    """A warning when one tick's inference took longer than the tick period, naming the NFE that fits."""
    budget = 1.0 / rate_hz
    if not compute_s > budget:
        return None
    step = max(compute_s - encode_s, 0.0) / max(nfe, 1)
    fit = nfe_that_fits(budget, encode_s, step)
    cost = f"encoder {encode_s * 1e3:.0f} ms + {nfe} steps x {step * 1e3:.1f} ms"
    if fit >= 1:
        advice = f"nfe {fit} fits (ros2 param set /policy nfe {fit})"
    else:
        advice = "even nfe 1 does not fit: lower rate_hz or use a faster device"
    return (f"tick over budget: inference took {compute_s * 1e3:.0f} ms > {budget * 1e3:.0f} ms at {rate_hz:g} Hz "
            f"({cost}); chunks come slower than {rate_hz:g} Hz and age; {advice}")
