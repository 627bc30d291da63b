"""Throttled warnings: one line per problem and period, saying how many were held back."""

from __future__ import annotations


class WarningThrottle:
    """`check(key, now_s)` returns the text to append when a warning for `key` may be logged, else None.

    A 10 Hz loop whose camera died would otherwise log ten identical lines a second; this logs the first
    at once, then at most one per `period_s`, each telling how many were suppressed meanwhile. A new key
    (another input, another reason) is logged at once.
    """

    def __init__(self, period_s: float = 2.0):
        if not period_s >= 0:
            raise ValueError(f"period_s must be >= 0, got {period_s}")
        self.period_s = period_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def check(self, key: str, now_s: float) -> str | None:
        last = self._last.get(key)
        if last is not None and now_s - last < self.period_s:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return None
        self._last[key] = now_s
        n = self._suppressed.pop(key, 0)
        return f" ({n} similar warnings suppressed in the last {now_s - last:.1f} s)" if n and last is not None else ""

    def clear(self, key: str | None = None) -> None:
        """Forget a key (the problem is gone: the next occurrence is news again)."""
        if key is None:
            self._last.clear()
            self._suppressed.clear()
        else:
            self._last.pop(key, None)
            self._suppressed.pop(key, None)
