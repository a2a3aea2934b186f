"""The command latency, measured from telemetry's echo of the last sequence number received.

Every wheel packet's send time is kept per robot. A telemetry packet that reports a new "last
command sequence received" k brackets the round trip D = downlink + uplink: the robot had
packet k when it sent the telemetry and not yet packet k + 1, so

    arrival − sent(k + 1)  <  D  ≤  arrival − sent(k)

(the lower bound is 0 while k + 1 has not been sent). How long the robot waited before sending its
telemetry only widens the bracket, it does not bias it. Over a window the bounds are combined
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
        self._sent: dict[int, collections.deque[tuple[int, int]]] = {}
        self._last_echo: dict[int, int] = {}
        self._brackets: collections.deque[tuple[int, int, int]] = collections.deque()
        self.echoes_unmatched = 0

    def sent(self, robot_id: int, seq: int, t_ns: int) -> None:
        """Wheel packet ``seq`` went to robot ``robot_id`` at ``t_ns``."""
        line = self._sent.get(robot_id)
        if line is None:
            line = self._sent[robot_id] = collections.deque(maxlen=self._history)
        line.append((t_ns, seq))

    def echoed(self, robot_id: int, last_seq: int, t_ns: int) -> bool:
        """Telemetry of robot ``robot_id`` arrived at ``t_ns`` reporting ``last_seq``; True when
        it gave a new bracket (a sequence number not echoed before and sent recently)."""
        if self._last_echo.get(robot_id) == last_seq:
            return False
        self._last_echo[robot_id] = last_seq
        line = self._sent.get(robot_id, ())
        after = None
        for t_sent, seq in reversed(line):
            if t_sent > t_ns:
                continue
            if seq == last_seq:
                high = t_ns - t_sent
                if high > self.max_round_trip_ns:
                    break
                low = 0 if after is None else t_ns - after
                self._brackets.append((t_ns, low, high))
                return True
            after = t_sent
        self.echoes_unmatched += 1      # from before a restart, or older than the history
        return False

    def estimate(self, t_ns: int) -> LatencyEstimate | None:
        """The estimate from the brackets of the last ``window_s`` (None: too few yet)."""
        start = t_ns - self.window_ns
        brackets = self._brackets
        while brackets and brackets[0][0] < start:
            brackets.popleft()
        if len(brackets) < self.min_samples:
            return None
        b = np.array(brackets, dtype=float)[:, 1:] / NS_PER_S
        low = float(np.percentile(b[:, 0], _LOW_Q))
        high = float(np.percentile(b[:, 1], _HIGH_Q))
        if low > high:            # jitter larger than the bracket: the midpoints' median
            low = high = float(np.median(b.mean(axis=1)))
        round_trip = 0.5 * (low + high)
        return LatencyEstimate(round_trip, 0.5 * (high - low),
                               (1.0 - self.uplink_share) * round_trip, len(b))

    def forget(self, robot_id: int) -> None:
        """Drop robot ``robot_id``'s send times (its sequence numbers restart)."""
        self._sent.pop(robot_id, None)
        self._last_echo.pop(robot_id, None)
