"""What the page is streamed: the newest bus messages, checked, and one ``Frame`` built from them.

Pure: ``StreamState.offer`` takes a payload as it came off the bus (name of the subscription, key,
bytes, arrival times) and ``frame`` builds the frame for an instant; the server owns the bus,
the clocks and the loop. Payloads are decoded on offer (only the newest of each key is ever
offered by the server), bad ones are counted and dropped.

Per-robot entries (plan, command, wheel set points, status) are dropped once the stack's clock
(the newest world or truth instant) has moved ``STALE_NS`` past their arrival, so a robot that
stopped being commanded stops showing a command; nothing expires while that clock stands still
(a paused simulator keeps its picture).
"""

from __future__ import annotations

import struct
import sys
from dataclasses import dataclass, field
from typing import Annotated

import msgspec
import numpy as np
from msgspec import Meta

from core import codec
from core.clock import NS_PER_MS, NS_PER_S
from core.geometry import world_to_robot
from core.keys import FieldKeys, TeamKeys, key_id
from core.msgs import (
    BallState,
    GameState,
    LoopStats,
    MotionGoal,
    OperatorCommand,
    ReplayState,
    RobotCommand,
    RobotState,
    RobotStatus,
    SimControlReply,
    SimTruth,
    Team,
    WorldState,
)
from core.packet import (
    CRC_OFFSET,
    WHEEL_MAGIC,
    WHEEL_SIZE,
    WHEEL_SPEED_UNITS_PER_RADPS,
    crc16_ccitt_false,
)
from ui.protocol import Frame, ReplayView, SimState, Timings

STALE_NS = NS_PER_S // 2
#: A world state this far behind the simulator's clock gives way to the simulator's truth.
WORLD_FRESH_NS = NS_PER_S
RATE_WINDOW_NS = NS_PER_S

_WHEELS = struct.Struct("<4h")
_WHEELS_OFFSET = 10
_CRC = struct.Struct("<H")

FiniteFloat = Annotated[float, Meta(ge=-sys.float_info.max, le=sys.float_info.max)]


class PlanPoint(msgspec.Struct, frozen=True):
    """The part of a ``core.msgs.PlanSample`` the page draws (other fields are skipped)."""

    x_m: FiniteFloat
    y_m: FiniteFloat


class PlanPath(msgspec.Struct, frozen=True):
    """A ``core.msgs.RobotPlan`` read as its path only.

    A view, not a second message: it decodes the same payload with the same field names
    (tests check they match RobotPlan's), the range checks rejecting NaN and infinities in C,
    without building a full ``PlanSample`` per point, which costs 50 times more (its
    ``__post_init__``); a 50-sample plan of 11 robots per frame would otherwise be most of the
    server's time.
    """

    t_ns: int
    robot_id: Annotated[int, Meta(ge=0, le=15)]
    samples: tuple[PlanPoint, ...] = ()


#: subscription name → message type (None: raw wheel packet bytes)
KINDS: dict[str, type | None] = {
    "world": WorldState, "truth": SimTruth, "referee": GameState, "operator": OperatorCommand,
    "goal": MotionGoal, "plan": PlanPath, "command": RobotCommand, "wheels": None,
    "status": RobotStatus, "loop": LoopStats,
}
PER_ROBOT = ("goal", "plan", "command", "wheels", "status")


def subscriptions(field_keys: FieldKeys, team_keys: TeamKeys) -> dict[str, str]:
    """Subscription name → key expression, for every kind in ``KINDS``."""
    return {"world": team_keys.world, "truth": field_keys.sim_truth,
            "referee": field_keys.referee, "operator": team_keys.operator,
            "goal": team_keys.goal("*"), "plan": team_keys.plan("*"),
            "command": team_keys.command("*"), "wheels": team_keys.wheels("*"),
            "status": team_keys.status("*"), "loop": team_keys.loop}


def wheel_setpoints(packet: bytes) -> tuple[float, float, float, float]:
    """The four wheel set points (rad/s) of a wheel packet, for display.

    Checks magic, length and CRC but not the version or the auth tag: a viewer has no key and
    needs none to read what was sent (DESIGN.md's layout is the same in every version).
    """
    if len(packet) < WHEEL_SIZE or packet[0] != WHEEL_MAGIC:
        raise codec.CodecError("wheel packet: bad magic or length")
    (crc,) = _CRC.unpack_from(packet, CRC_OFFSET)
    if crc != crc16_ccitt_false(packet[:CRC_OFFSET]):
        raise codec.CodecError("wheel packet: CRC mismatch")
    w = _WHEELS.unpack_from(packet, _WHEELS_OFFSET)
    s = WHEEL_SPEED_UNITS_PER_RADPS
    return (w[0] / s, w[1] / s, w[2] / s, w[3] / s)


def body_velocities(world: WorldState) -> tuple[tuple[float, float, float], ...]:
    """Each tracked robot's velocity in its own frame (v_x forward, v_y left, ω), as robots."""
    if not world.robots:
        return ()
    a = np.array([(r.vx_mps, r.vy_mps, r.theta_rad, r.omega_radps) for r in world.robots])
    bx, by = world_to_robot(a[:, 0], a[:, 1], a[:, 2])
    return tuple(zip(bx.tolist(), by.tolist(), a[:, 3].tolist(), strict=True))


def truth_as_world(truth: SimTruth) -> WorldState:
    """The simulator's truth in the shape of a world state (when no tracker runs)."""
    b = truth.ball
    return WorldState(
        t_ns=truth.t_ns,
        robots=tuple(RobotState(team=r.team, robot_id=r.robot_id, x_m=r.x_m, y_m=r.y_m,
                                theta_rad=r.theta_rad, vx_mps=r.vx_mps, vy_mps=r.vy_mps,
                                omega_radps=r.omega_radps) for r in truth.robots),
        ball=BallState(x_m=b.x_m, y_m=b.y_m, vx_mps=b.vx_mps, vy_mps=b.vy_mps, z_m=b.z_m))


def plan_polyline_mm(plan: PlanPath, points: int) -> tuple[int, ...]:
    """The planned path as a flat (x0, y0, x1, y1, ...) polyline in whole millimetres: every
    k-th point so that at most ``points`` remain, and the last. All the page draws, in a tenth
    of the JSON the samples take."""
    samples = plan.samples
    n = len(samples)
    step = max(1, -(-(n - 1) // max(1, points - 1)))
    picked = [*samples[:n - 1:step], samples[-1]] if n else []
    return tuple(v for s in picked for v in (round(s.x_m * 1000.0), round(s.y_m * 1000.0)))


@dataclass
class _Entry:
    value: object
    ref_ns: int          # the stack's clock when it arrived


@dataclass
class StreamState:
    """The newest checked value of every subscription; ``frame`` turns them into a ``Frame``."""

    team: Team
    plan_points: int = 40
    world: WorldState | None = None
    world_rx_wall_ns: int | None = None
    world_rx_mono_ns: int | None = None
    truth: SimTruth | None = None
    truth_rx_wall_ns: int | None = None
    truth_rx_mono_ns: int | None = None
    game: GameState | None = None
    operator: OperatorCommand | None = None
    loop: LoopStats | None = None
    sim: SimControlReply | None = None
    replay: ReplayState | None = None
    replay_polled_mono_ns: int = 0
    goals: dict[int, MotionGoal] = field(default_factory=dict)
    robots: dict[str, dict[int, _Entry]] = field(
        default_factory=lambda: {k: {} for k in PER_ROBOT if k != "goal"})
    received: dict[str, int] = field(default_factory=lambda: dict.fromkeys(KINDS, 0))
    rejected: int = 0
    last_error: str = ""
    changed: bool = False
    seq: int = 0
    build_us: float = 0.0
    _rates: dict[str, float] = field(default_factory=dict)
    _rate_mark: tuple[int, dict[str, int]] | None = None
    _body: tuple[WorldState | None, tuple] = (None, ())
    _truth_world: tuple[SimTruth | None, WorldState | None] = (None, None)

    @property
    def ref_ns(self) -> int:
        """The stack's clock as seen here: the newest world or truth instant (0 before any)."""
        return max(self.world.t_ns if self.world else 0, self.truth.t_ns if self.truth else 0)

    def offer(self, name: str, key: str, payload: bytes, rx_wall_ns: int,
              rx_mono_ns: int) -> bool:
        """Take one payload of subscription ``name`` that arrived on ``key``; False (counted)
        when it does not decode or its key and content disagree."""
        try:
            self._take(name, key, payload, rx_wall_ns, rx_mono_ns)
        except (codec.CodecError, KeyError) as exc:
            self.rejected += 1
            self.last_error = f"{key}: {exc}"
            return False
        self.received[name] += 1
        self.changed = True
        return True

    def _take(self, name: str, key: str, payload: bytes, rx_wall_ns: int,
              rx_mono_ns: int) -> None:
        kind = KINDS[name]
        if name in PER_ROBOT:
            robot_id = key_id(key)
            if robot_id is None or robot_id > 15:
                raise KeyError("no robot id 0..15 at the end of the key")
            if kind is None:
                value = wheel_setpoints(payload)
            else:
                value = codec.decode(kind, payload)
                if value.robot_id != robot_id:
                    raise KeyError(f"message for robot {value.robot_id} on the key of {robot_id}")
                if isinstance(value, RobotStatus) and value.team != self.team:
                    raise KeyError(f"status of a {value.team} robot on {self.team}'s key")
            if name == "goal":
                self.goals[robot_id] = value
            else:
                if name == "plan":
                    value = plan_polyline_mm(value, self.plan_points)
                self.robots[name][robot_id] = _Entry(value, self.ref_ns)
            return
        value = codec.decode(kind, payload)
        if name == "world":
            self.world, self.world_rx_wall_ns, self.world_rx_mono_ns = (value, rx_wall_ns,
                                                                        rx_mono_ns)
        elif name == "truth":
            self.truth, self.truth_rx_wall_ns, self.truth_rx_mono_ns = (value, rx_wall_ns,
                                                                        rx_mono_ns)
        elif name == "referee":
            self.game = value
        elif name == "loop":
            self.loop = value
        else:
            self.operator = value

    def _drawn(self) -> tuple[str, WorldState | None, int | None]:
        """(source, state, arrival wall ns) of what the page should draw: the world state, or
        the truth when there is none or it lags the simulator's clock by ``WORLD_FRESH_NS`` (no
        tracker runs); a paused simulator stops both clocks and changes nothing."""
        if self.truth is not None and (self.world is None
                                       or self.truth.t_ns - self.world.t_ns > WORLD_FRESH_NS):
            cached, converted = self._truth_world
            if cached is not self.truth:
                converted = truth_as_world(self.truth)
                self._truth_world = (self.truth, converted)
            return "truth", converted, self.truth_rx_wall_ns
        if self.world is not None:
            return "world", self.world, self.world_rx_wall_ns
        return "none", None, None

    def _fresh(self, name: str) -> dict:
        ref = self.ref_ns
        table = self.robots[name]
        for rid in [rid for rid, e in table.items() if ref - e.ref_ns > STALE_NS]:
            del table[rid]
        return {rid: e.value for rid, e in table.items()}

    def _update_rates(self, now_mono_ns: int) -> None:
        if self._rate_mark is None:
            self._rate_mark = (now_mono_ns, dict(self.received))
            return
        t0, counts = self._rate_mark
        dt = now_mono_ns - t0
        if dt >= RATE_WINDOW_NS:
            self._rates = {k: round((self.received[k] - counts[k]) * NS_PER_S / dt, 1)
                           for k in KINDS}
            self._rate_mark = (now_mono_ns, dict(self.received))

    def frame(self, now_wall_ns: int, now_mono_ns: int, clients: int) -> Frame:
        """The frame for now; clears ``changed``."""
        self.seq += 1
        self.changed = False
        self._update_rates(now_mono_ns)
        source, world, rx_wall = self._drawn()
        if world is not None and self._body[0] is not world:
            self._body = (world, body_velocities(world))
        commands = self._fresh("command")
        newest_rx = max((t for t in (self.world_rx_wall_ns, self.truth_rx_wall_ns)
                         if t is not None), default=None)
        lag = lead = None
        if self.world is not None and self.truth is not None:
            lag = (self.truth.t_ns - self.world.t_ns) / NS_PER_MS
        if self.world is not None and commands:
            lead = (max(c.t_ns for c in commands.values()) - self.world.t_ns) / NS_PER_MS
        return Frame(
            seq=self.seq, wall_ms=now_wall_ns / NS_PER_MS,
            rx_wall_ms=None if rx_wall is None else rx_wall / NS_PER_MS,
            data_age_ms=None if newest_rx is None else (now_wall_ns - newest_rx) / NS_PER_MS,
            t_ns=None if world is None else world.t_ns, source=source, world=world,
            body=self._body[1] if world is not None else (),
            goals=dict(self.goals), plans=self._fresh("plan"), commands=commands,
            wheels=self._fresh("wheels"), status=self._fresh("status"), game=self.game,
            operator=self.operator, sim=self._sim_state(), replay=self._replay_state(now_mono_ns),
            timings=Timings(rates_hz=self._rates, tracker_lag_ms=lag, command_lead_ms=lead,
                            build_us=self.build_us, clients=clients, rejected=self.rejected),
            loop=self.loop)

    def _sim_state(self) -> SimState | None:
        s = self.sim
        if s is None:
            return None
        t = max(s.t_ns, self.truth.t_ns if self.truth is not None else 0)
        return SimState(t_ns=t, paused=s.paused, speed=s.speed, dt_ns=s.dt_ns)

    def set_replay(self, reply: ReplayState | None, polled_mono_ns: int) -> None:
        """The replay's answer to a poll (None: no replay answers)."""
        self.replay, self.replay_polled_mono_ns = reply, polled_mono_ns
        self.changed = True

    def _replay_state(self, now_mono_ns: int) -> ReplayView | None:
        """The replay's position now: the polled one, moved on at its speed while it plays."""
        r = self.replay
        if r is None:
            return None
        position = r.position_s
        if not (r.paused or r.finished):
            position = min(r.duration_s, position + (now_mono_ns - self.replay_polled_mono_ns)
                           / NS_PER_S * r.speed)
        return ReplayView(position_s=position, duration_s=r.duration_s, paused=r.paused,
                          speed=r.speed, finished=r.finished, source=r.source)
