"""Readings of another computer's clock mapped onto our ``t_ns``.

SSL-Vision stamps ``t_capture``/``t_sent`` and the game controller its packets with their own wall
clocks: offset from ours by anything (our ``t_ns`` is monotonic, theirs is the epoch) and running
at a slightly different rate (crystals differ by tens of ppm). ``RemoteClock`` learns the map from
pairs (remote send time, local receive time): every pair satisfies

    local_receive = remote_send + offset(remote_send) + delay,  delay >= 0,

so the lowest ``local − remote`` seen is the offset plus the smallest network delay. The pairs are
grouped into bins of ``bin_s`` of remote time; the minimum of each bin lies on or just above the
line offset(r) = a + b·r. A least-squares line through the bin minima of the last ``window_s``
gives the rate b (robust to drift: it is the drift), and is then lowered until no bin minimum lies
below it: the lower envelope. Delayed packets only raise a bin's other samples, never its minimum.

The one-way delay floor (propagation, the sender's socket after stamping) cannot be observed from
one direction; mapped times are late by it, typically tens of µs on a switched LAN.
``uncertainty_ns`` is the RMS distance of the bin minima from the envelope: how well the floor is
pinned down, which is what varies. A remote clock that jumps (NTP step, restart) by more than
``jump_s`` restarts the estimate: a jump ahead once three readings agree on it (one wrong
timestamp never moves the map), a jump back once every packet for ``jump_confirm_s`` of our time
came late by more than ``jump_s``.
"""

from __future__ import annotations

import math
import time

import numpy as np

from core.clock import NS_PER_S

JUMP_CONFIRM = 3      # readings that must agree before the map follows a jump ahead


class RemoteClock:
    """Map of one remote clock onto the local one; feed ``observe``, read ``to_local``.

    All arithmetic on full readings is in integers (an epoch reading in ns needs 61 bits, more
    than a float64 holds exactly); the fit works on differences to the first pair.
    """

    def __init__(self, window_s: float = 30.0, bin_s: float = 0.5, jump_s: float = 0.05,
                 min_fit_span_s: float = 2.0, jump_confirm_s: float = 1.0) -> None:
        for name, value in (("window_s", window_s), ("bin_s", bin_s), ("jump_s", jump_s),
                            ("jump_confirm_s", jump_confirm_s)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"RemoteClock: {name} must be a finite value > 0, got {value}")
        if window_s < 2 * bin_s:
            raise ValueError(f"RemoteClock: window_s {window_s} must span at least two bins of "
                             f"{bin_s} s")
        self._bin_ns = round(bin_s * NS_PER_S)
        self._max_bins = int(window_s / bin_s)
        self._jump_ns = round(jump_s * NS_PER_S)
        self._min_span_ns = round(min_fit_span_s * NS_PER_S)
        self._confirm_ns = round(jump_confirm_s * NS_PER_S)
        self.samples = 0
        self.resets = 0
        self._reset()

    def _reset(self) -> None:
        self._bins: dict[int, tuple[int, int]] = {}   # bin → (remote − origin, local − remote − d0)
        self._origin_ns: int | None = None            # first remote reading: the fit's origin
        self._d0_ns = 0                               # first local − remote
        self._a_ns = 0.0                              # envelope at the origin, relative to d0
        self._rate = 0.0                              # d(offset)/d(remote): the drift
        self._spread_ns = math.inf
        self._late_since: int | None = None           # local time a run of late samples began
        self._early: list[tuple[int, int]] = []       # readings agreeing on a jump ahead

    @property
    def ready(self) -> bool:
        """True once at least one pair was observed."""
        return self._origin_ns is not None

    @property
    def drift_ppm(self) -> float:
        """How much faster the local clock runs than the remote one, in parts per million."""
        return self._rate * 1e6

    @property
    def uncertainty_ns(self) -> float:
        """RMS distance of the bin minima from the envelope (inf before two bins are in)."""
        return self._spread_ns

    def _excess_ns(self, remote_ns: int, d_ns: int) -> float:
        """How far local − remote = ``d_ns`` lies above the envelope at ``remote_ns``."""
        return (d_ns - self._d0_ns) - (self._a_ns + self._rate * (remote_ns - self._origin_ns))

    def offset_ns(self, remote_ns: int) -> int:
        """local − remote at remote reading ``remote_ns`` (without the unobservable floor)."""
        if self._origin_ns is None:
            raise ValueError("RemoteClock: no observation yet")
        return self._d0_ns + round(self._a_ns + self._rate * (int(remote_ns) - self._origin_ns))

    def to_local(self, remote_ns: int) -> int:
        """The local ``t_ns`` of the instant the remote clock read ``remote_ns``."""
        return int(remote_ns) + self.offset_ns(remote_ns)

    def observe(self, remote_ns: int, local_ns: int) -> None:
        """One message stamped ``remote_ns`` by the sender, received at local ``local_ns``."""
        remote_ns, local_ns = int(remote_ns), int(local_ns)
        d = local_ns - remote_ns
        self.samples += 1
        if self._origin_ns is not None:
            excess = self._excess_ns(remote_ns, d)
            if excess < -self._jump_ns:
                # earlier than any delay allows: the remote clock jumped ahead, or this one
                # reading is wrong; restart once ``JUMP_CONFIRM`` readings agree on the jump
                if self._early and abs(d - self._early[0][1]) > self._jump_ns:
                    self._early.clear()
                self._early.append((remote_ns, d))
                if len(self._early) < JUMP_CONFIRM:
                    return
                early = self._early
                self._restart()
                for r, dd in early[:-1]:
                    self._add(r, dd)
            elif excess > self._jump_ns:
                # late packets are normal; only late ones for ``jump_confirm_s`` of our time
                # mean the remote clock went back
                if self._late_since is None:
                    self._late_since = local_ns
                if local_ns - self._late_since < self._confirm_ns:
                    return
                self._restart()
            else:
                self._late_since = None
                self._early.clear()
        self._add(remote_ns, d)

    def _add(self, remote_ns: int, d: int) -> None:
        if self._origin_ns is None:
            self._origin_ns, self._d0_ns = remote_ns, d
        key = remote_ns // self._bin_ns
        entry = (remote_ns - self._origin_ns, d - self._d0_ns)
        best = self._bins.get(key)
        if best is not None and best[1] <= entry[1]:
            return
        self._bins[key] = entry
        if len(self._bins) > self._max_bins:
            for old in sorted(self._bins)[: len(self._bins) - self._max_bins]:
                del self._bins[old]
        self._fit()

    def _restart(self) -> None:
        self.resets += 1
        self._reset()

    def _fit(self) -> None:
        """The rate from the closed bins (the newest one's minimum may still be a late packet),
        then the line lowered until no bin minimum, the newest included, lies below it."""
        keys = sorted(self._bins)
        pts = np.array([self._bins[k] for k in keys], dtype=np.float64)
        r, d = pts[:, 0], pts[:, 1]
        closed_r, closed_d = r[:-1], d[:-1]
        if len(closed_r) >= 3 and closed_r.max() - closed_r.min() >= self._min_span_ns:
            rate, a = np.polyfit(closed_r, closed_d, 1)
        else:
            rate, a = 0.0, 0.0
        residual = d - (a + rate * r)
        low = float(residual.min())
        self._a_ns, self._rate = float(a) + low, float(rate)
        above = (residual - low)[:-1]
        self._spread_ns = (float(np.sqrt(np.mean(above * above))) if len(above) >= 1
                           else math.inf)


class EpochMap:
    """Our ``t_ns`` → seconds since the epoch, for the timestamps league packets carry.

    League tools expect wall-clock times; ours are monotonic (or sim) time. The map is one
    constant offset fixed when it is made, so the times we send run exactly at our clock's rate.
    """

    def __init__(self, offset_ns: int) -> None:
        self.offset_ns = int(offset_ns)

    @classmethod
    def now(cls, t_ns: int | None = None) -> EpochMap:
        """The map that sends our reading ``t_ns`` (default: ``time.monotonic_ns()``) to the
        wall clock's reading now."""
        local = time.monotonic_ns() if t_ns is None else int(t_ns)
        return cls(time.time_ns() - local)

    def epoch_ns(self, t_ns: int) -> int:
        return int(t_ns) + self.offset_ns

    def epoch_s(self, t_ns: int) -> float:
        """Seconds since the epoch (float64: 0.2 µs steps in this century)."""
        ns = self.epoch_ns(t_ns)
        return ns // NS_PER_S + (ns % NS_PER_S) / NS_PER_S

    def epoch_us(self, t_ns: int) -> int:
        return self.epoch_ns(t_ns) // 1000


INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1


def fits_t_ns(*t_ns: int) -> bool:
    """True when every time fits the int64 a ``t_ns`` travels as on the bus."""
    return all(INT64_MIN <= t <= INT64_MAX for t in t_ns)


def seconds_to_ns(t_s: float) -> int:
    """A league timestamp in float seconds as integer ns (exact to the float's own precision)."""
    whole = int(t_s // 1)
    return whole * NS_PER_S + round((t_s - whole) * NS_PER_S)
