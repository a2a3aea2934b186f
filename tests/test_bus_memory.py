"""Bounded memory under junk: a latest-value store keeps only the keys of robots on the field, so
goals on made-up keys grow nothing, and the planner still follows the goals of its robots."""

from __future__ import annotations

import time
import tracemalloc

import pytest
from support import free_port

from control.config import RobotConfig
from core import codec
from core.bus import MAX_LATEST_KEYS, Bus, BusConfig, Latest
from core.geometry import field
from core.keys import TeamKeys
from core.msgs import MotionGoal, PoseGoal, RobotCommand, RobotState, StopGoal, WorldState
from planner.config import PlannerConfig
from planner.node import PlannerNode

pytestmark = pytest.mark.timeout(120)

KEYS = TeamKeys("blue")
JUNK = codec.encode(MotionGoal(t_ns=0, robot_id=0, target=StopGoal()))


def _flood(inbox: Latest, n: int, tag: str) -> None:
    """``n`` goals as they arrive from the bus, each on a key of its own."""
    for i in range(n):
        inbox._offer(KEYS.goal(f"{tag}{i}"), JUNK)


def _rss_mib() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * 4096 / 2**20


def test_300_000_goals_on_distinct_keys_grow_no_store():
    """The issue's flood (it grew the match host from 81 to 144 MiB, for good)."""
    ours = [KEYS.goal(i) for i in range(6)]
    inbox: Latest = Latest(MotionGoal, keys=ours)
    _flood(inbox, 20_000, "warm")                     # the allocator's pools exist already
    rss0 = _rss_mib()
    _flood(inbox, 300_000, "junk")
    assert inbox.values() == {} and inbox.rejected_keys == 320_000
    assert _rss_mib() - rss0 < 16.0
    inbox._offer(ours[2], JUNK)          # a robot on the field still gets through
    assert list(inbox.take()) == [ours[2]]


def test_a_store_without_a_key_set_keeps_the_first_keys_up_to_its_cap():
    capped: Latest = Latest(MotionGoal)
    _flood(capped, MAX_LATEST_KEYS, "first")
    _flood(capped, 20_000, "later")
    assert len(capped.values()) == MAX_LATEST_KEYS and capped.rejected_keys == 20_000
    assert all(k.rsplit("/", 1)[1].startswith("first") for k in capped.values())


def test_junk_goals_over_loopback_grow_no_memory_and_the_planner_still_follows_its_goal():
    port = free_port()
    host = Bus(BusConfig(listen=(f"tcp/127.0.0.1:{port}",)))
    junk = Bus(BusConfig(listen=("tcp/127.0.0.1:0",), connect=(f"tcp/127.0.0.1:{port}",)))
    try:
        planner = PlannerNode(host, PlannerConfig(), dict.fromkeys([0, 1], RobotConfig()), "blue",
                              field("B"), team_keys=KEYS)
        commands = host.latest(KEYS.command(0), RobotCommand)
        deadline = time.monotonic() + 10
        while not host.peers() and time.monotonic() < deadline:
            time.sleep(0.01)
        n = 40_000
        tracemalloc.start()
        for i in range(n):
            junk._session.put(KEYS.goal(f"junk{i}"), JUNK)   # no publisher cached per key
            if i == 2000:
                before = tracemalloc.get_traced_memory()[0]
        junk.publish(KEYS.goal(0), MotionGoal(t_ns=0, robot_id=0,
                                              target=PoseGoal(x_m=1.0, y_m=0.0, theta_rad=0.0)))
        inbox = planner._goals
        last, quiet_since = -1, time.monotonic()
        while time.monotonic() < deadline + 50:     # until the flood has drained (Zenoh's plain
            if inbox.rejected_keys != last:        # put may drop some under load)
                last, quiet_since = inbox.rejected_keys, time.monotonic()
            elif inbox.received and (last == n or time.monotonic() - quiet_since > 1.0):
                break
            time.sleep(0.02)
        grown = tracemalloc.get_traced_memory()[0] - before
        tracemalloc.stop()
        assert inbox.received == 1 and list(inbox.values()) == [KEYS.goal(0)]
        assert 0.9 * n <= inbox.rejected_keys <= n
        assert grown < 1024 * 1024, f"{grown / 2**20:.1f} MiB kept for junk keys"
        host.publish(KEYS.world, WorldState(t_ns=0, robots=(
            RobotState(team="blue", robot_id=0, x_m=0.0, y_m=0.0, theta_rad=0.0),)))
        host.settle()
        for k in range(1, 6):
            planner.tick(k * 10_000_000)
            host.settle()
        cmd = commands.get(KEYS.command(0))
        assert cmd is not None and cmd.vx_mps > 0.05 and abs(cmd.vy_mps) < 0.05
        assert set(planner.goals) == {0}
    finally:
        tracemalloc.stop()
        junk.close()
        host.close()
