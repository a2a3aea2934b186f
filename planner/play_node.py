"""The play layer on the bus: WorldState, the referee and the field geometry in, one MotionGoal per
robot out on ``{team}/planner/goal/{id}``, every tick (the planner turns them into commands).

The field is the one SSL-Vision (or our own vision) announced on ``{field}/vision/geometry`` once
such a message arrived, the configured division before. A tick that fails is counted and logged
(at most once a second) and every robot is told to stop; the next tick starts from what arrives.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping

from control.config import RobotConfig
from core.bus import Bus
from core.geometry import FieldGeometry
from core.keys import FieldKeys, TeamKeys
from core.msgs import (
    GameState,
    MotionGoal,
    PoseGoal,
    RobotStatus,
    StopGoal,
    Team,
    VisionGeometry,
    WorldState,
)
from core.ssl_vision import field_geometry
from planner.play import Play, PlayConfig
from planner.skills import Action

log = logging.getLogger(__name__)
#: Ball-sensor readings older than this are not used (the robot's telemetry stopped).
SENSOR_FRESH_NS = 100_000_000
#: Robots and balls further out than this are nobody's: the world state is not played from.
MAX_COORD_M = 100.0


def goal_of(rid: int, a: Action, t_ns: int) -> MotionGoal:
    """The MotionGoal that carries ``a`` to the planner."""
    target = StopGoal() if a.stop else PoseGoal(x_m=a.x_m, y_m=a.y_m, theta_rad=a.theta_rad)
    return MotionGoal(t_ns=t_ns, robot_id=rid, target=target, avoid_ball=a.avoid_ball,
                      max_speed_mps=a.max_speed_mps, kick_speed_mps=a.kick_speed_mps, chip=a.chip,
                      dribbler_pct=a.dribbler_pct, keep_on_field=a.keep_on_field)


#: A new action whose target moved less than this is the goal already sent (so the planner keeps
#: its plan instead of replanning for a millimetre).
SAME_M = 0.01
SAME_RAD = 0.02


def _same(a: Action, b: Action) -> bool:
    return (math.hypot(a.x_m - b.x_m, a.y_m - b.y_m) < SAME_M
            and abs(math.remainder(a.theta_rad - b.theta_rad, math.tau)) < SAME_RAD
            and (a.avoid_ball, a.max_speed_mps, a.kick_speed_mps, a.chip, a.dribbler_pct, a.stop,
                 a.keep_on_field)
            == (b.avoid_ball, b.max_speed_mps, b.kick_speed_mps, b.chip, b.dribbler_pct, b.stop,
                b.keep_on_field))


def _sane(world: WorldState) -> bool:
    pts = [(r.x_m, r.y_m) for r in world.robots]
    if world.ball is not None:
        pts.append((world.ball.x_m, world.ball.y_m))
    return all(abs(x) <= MAX_COORD_M and abs(y) <= MAX_COORD_M for x, y in pts)


class PlayNode:
    """Owns the play layer's bus traffic; ``tick(t_ns)`` runs at the planner's rate, before it."""

    def __init__(self, bus: Bus, cfg: PlayConfig, team: Team, robots: Mapping[int, RobotConfig],
                 geometry: FieldGeometry, field_keys: FieldKeys | None = None,
                 team_keys: TeamKeys | None = None, *, ball_radius_m: float) -> None:
        self.bus = bus
        self.team = team
        self.keys = team_keys or TeamKeys(team)
        fk = field_keys or FieldKeys()
        self.base_geometry = geometry
        self.play = Play(cfg, team, robots, geometry, ball_radius_m)
        self._world = bus.latest(self.keys.world, WorldState)
        self._referee = bus.latest(fk.referee, GameState)
        self._geometry = bus.latest(fk.geometry, VisionGeometry)
        self._status = bus.latest(self.keys.status("*"), RobotStatus)
        self._referee_key, self._geometry_key = fk.referee, fk.geometry
        self._goal_keys = {rid: self.keys.goal(rid) for rid in self.play.ids}
        self._field: tuple[VisionGeometry, FieldGeometry] | None = None
        self._sent: dict[int, Action] = {}
        self.errors = 0
        self.rejected_worlds = 0
        self._logged = -math.inf
        self.tick_s = 0.0            # wall time of the last tick (for the loop's timings)

    @property
    def geometry(self) -> FieldGeometry:
        """The field in use: the announced geometry, else the configured one."""
        vg = self._geometry.get(self._geometry_key)
        if vg is None:
            return self.base_geometry
        if self._field is None or self._field[0] is not vg:
            try:
                self._field = (vg, field_geometry(vg.field, self.base_geometry))
            except (ValueError, TypeError) as exc:
                self._note(f"geometry not usable: {exc}")
                return self.base_geometry
        return self._field[1]

    def tick(self, t_ns: int) -> None:
        start = time.perf_counter()
        try:
            self._tick(t_ns)
        except Exception:
            self.errors += 1
            self._note("tick failed; robots told to stop", exc_info=True)
            for rid, key in self._goal_keys.items():
                self.bus.publish(key, MotionGoal(t_ns=t_ns, robot_id=rid, target=StopGoal()))
            self._sent.clear()
            self.play.mem.skills.clear()
        self.tick_s = time.perf_counter() - start

    def _tick(self, t_ns: int) -> None:
        world = self._world.get(self.keys.world)
        if world is None:
            return
        if not _sane(world):
            self.rejected_worlds += 1
            self._note("world state with coordinates beyond 100 m ignored")
            return
        game = self._referee.get(self._referee_key)
        sensors = {s.robot_id: s.ball_in_dribbler for s in self._status.values().values()
                   if t_ns - s.t_ns <= SENSOR_FRESH_NS}
        for rid, action in self.play.tick(t_ns, world, game, self.geometry, sensors).items():
            last = self._sent.get(rid)
            if last is not None and _same(last, action):
                continue                     # the planner keeps the goal (and its plan)
            self._sent[rid] = action
            self.bus.publish(self._goal_keys[rid], goal_of(rid, action, t_ns))

    def _note(self, what: str, exc_info: bool = False) -> None:
        now = time.monotonic()
        if now - self._logged >= 1.0:
            self._logged = now
            log.warning("play (%s): %s (%d errors so far)", self.team, what, self.errors,
                        exc_info=exc_info)
