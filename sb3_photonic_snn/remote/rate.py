"""A per-user rate limit for the chip server: a token bucket per user name.  No RL imports."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable


class RateLimit:
    """At most ``rate`` calls per second per user, in bursts of at most ``burst`` (a token bucket each:
    full at the start, refilled at ``rate`` per second).  The buckets are keyed by the server's user names
    (those of its tokens file), so their number is bounded.

    :param rate: calls per second per user (finite, > 0).
    :param burst: calls a user may make at once after a pause; None: one second's worth (at least 1).
    :param clock: seconds, monotonic (``time.monotonic``; a test passes its own).
    """

    def __init__(
        self, rate: float, burst: int | None = None, clock: Callable[[], float] = time.monotonic
    ) -> None:
        if not (isinstance(rate, int | float) and math.isfinite(rate) and rate > 0):
            raise ValueError(f"rate must be a finite number of calls per second > 0, got {rate!r}")
        burst = max(1, math.ceil(rate)) if burst is None else burst
        if not (isinstance(burst, int) and burst >= 1):
            raise ValueError(f"burst must be an int >= 1, got {burst!r}")
        self.rate, self.burst, self.clock = float(rate), burst, clock
        self._buckets: dict[str, tuple[float, float]] = {}  # user -> (calls left, when counted)
        self._lock = threading.Lock()

    def allow(self, user: str) -> bool:
        """Whether ``user`` may make a call now (and if so, the call is counted)."""
        now = self.clock()
        with self._lock:
            left, then = self._buckets.get(user, (float(self.burst), now))
            left = min(float(self.burst), left + (now - then) * self.rate)
            allowed = left >= 1.0
            self._buckets[user] = (left - 1.0 if allowed else left, now)
        return allowed
