"""The command latency, measured from telemetry's echo of the last sequence number received.

Every wheel packet's send time is kept per robot. A telemetry packet that reports a new "last
command sequence received" k brackets the round trip D = downlink + uplink: the robot had
packet k when it sent the telemetry and not yet packet k + 1, so

    arrival − sent(k + 1)  <  D  ≤  arrival − sent(k)

(the lower bound is 0 while k + 1 has not been sent). The upper bound is taken from the first
telemetry that reports k (later ones only add their wait), the lower bound from every one (the
last before k + 1 arrives is the tightest). How long the robot waits before sending telemetry
only widens the brackets, it does not bias them. Over a window the bounds are combined
robustly: the 90th percentile of the lower bounds (a lost packet k + 1 makes its lower bound too
high) and the 10th percentile of the upper bounds; their midpoint is the round trip, half their
distance its uncertainty. The one-way command latency is the round trip minus the uplink's share
(``uplink_share_frac``: 0.5 for a symmetric radio link, 0 when telemetry comes back without
delay, as from the simulator). See docs/radio.md.

Pure: time comes in as arguments (integer ns).
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

import numpy as np

from core.clock import NS_PER_S

_LOW_Q, _HIGH_Q = 90.0, 10.0
_SEQ_MOD = 1 << 16


@dataclass(frozen=True)
class LatencyEstimate:
    """Round trip (s), its uncertainty (half the bracket, s), the one-way command latency (s) and
    how many echoes the window held."""

    round_trip_s: float
    spread_s: float
    one_way_s: float
    samples: int


class LatencyEstimator:
    """Send times per robot and the round-trip brackets of the last ``window_s``."""

    def __init__(self, window_s: float, uplink_share_frac: float, max_round_trip_s: float,
                 min_samples: int = 5, history: int = 512) -> None:
        self.window_ns = round(window_s * NS_PER_S)
        self.uplink_share = float(uplink_share_frac)
        self.max_round_trip_ns = round(max_round_trip_s * NS_PER_S)
        self.min_samples = min_samples
        self._history = history
        # per robot: sequence number → send time, and the numbers in sending order (to evict)
        self._sent: dict[int, dict[int, int]] = {}
        self._order: dict[int, collections.deque[tuple[int, int]]] = {}
        self._last_echo: dict[int, int] = {}
        self._low: collections.deque[tuple[int, int]] = collections.deque()
        self._high: collections.deque[tuple[int, int]] = collections.deque()
        self.echoes_unmatched = 0

    def sent(self, robot_id: int, seq: int, t_ns: int) -> None:
        """Wheel packet ``seq`` went to robot ``robot_id`` at ``t_ns``."""
        sent = self._sent.get(robot_id)
        if sent is None:
            sent = self._sent[robot_id] = {}
            self._order[robot_id] = collections.deque()
        order = self._order[robot_id]
        sent[seq] = t_ns
        order.append((seq, t_ns))
        if len(order) > self._history:
            old, t_old = order.popleft()
            if sent.get(old) == t_old:        # not sent again since (a restart, a wrap)
                del sent[old]

    def echoed(self, robot_id: int, last_seq: int, t_ns: int) -> bool:
        """Telemetry of robot ``robot_id`` arrived at ``t_ns`` reporting ``last_seq``; True when
        it bounded the round trip (``last_seq`` was sent recently)."""
        new = self._last_echo.get(robot_id) != last_seq
        self._last_echo[robot_id] = last_seq
        sent = self._sent.get(robot_id, {})
        t_sent = sent.get(last_seq)
        if t_sent is None or not 0 <= t_ns - t_sent <= self.max_round_trip_ns:
            self.echoes_unmatched += 1  # from before a restart, or older than the history
            return False
        after = sent.get((last_seq + 1) % _SEQ_MOD)
        low = t_ns - after if after is not None and t_sent < after <= t_ns else 0
        self._low.append((t_ns, low))
        if new:
            self._high.append((t_ns, t_ns - t_sent))
        return True

    def estimate(self, t_ns: int) -> LatencyEstimate | None:
        """The estimate from the brackets of the last ``window_s`` (None: too few yet)."""
        start = t_ns - self.window_ns
        for bounds in (self._low, self._high):
            while bounds and bounds[0][0] < start:
                bounds.popleft()
        if len(self._high) < self.min_samples:
            return None
        lows = np.array([b for _, b in self._low], dtype=float) / NS_PER_S
        highs = np.array([b for _, b in self._high], dtype=float) / NS_PER_S
        low = float(np.percentile(lows, _LOW_Q))
        high = float(np.percentile(highs, _HIGH_Q))
        if low > high:            # jitter wider than the brackets: meet in the middle
            low = high = 0.5 * (low + high)
        round_trip = 0.5 * (low + high)
        return LatencyEstimate(round_trip, 0.5 * (high - low),
                               (1.0 - self.uplink_share) * round_trip, len(highs))

    def forget(self, robot_id: int) -> None:
        """Drop robot ``robot_id``'s send times (its sequence numbers restart)."""
        self._sent.pop(robot_id, None)
        self._order.pop(robot_id, None)
        self._last_echo.pop(robot_id, None)
