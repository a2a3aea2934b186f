"""Referee rules as pure functions: what each command allows our robots to do.

Implemented (SSL rules; see docs/planner.md for the exact choices):

- HALT: every robot brakes to rest at ``halt_brake_mps2`` (well inside the 2 s the rules give)
  and then stands still (no feedback motion).
- STOP: speed ≤ 1.5 m/s (planned at 1.5 − margin, commands clamped at 1.5 − margin/2; a first-order
  drive never overshoots its command) and ≥ 0.5 m from the ball
  (goal moved out, ball circle an obstacle); 0.2 m from the opponent defense area.
- Free kicks: the defending team keeps 0.5 m from the ball; the kicking team keeps 0.2 m from the
  opponent defense area (except the ball-handling robot, which the skill layer names).
- Ball placement by the opponent: our robots keep 0.5 m from the corridor between the ball and
  the placement position and obey the STOP speed.
- Kick-off / penalty preparation: the defending team keeps 0.5 m from the ball.
- Timeouts: treated like STOP (robots may be handled by people).
- Defense areas, always: robots other than our keeper stay out of our own defense area (the rules
  forbid touching the ball there; staying out avoids the foul), and every robot stays out of the
  opponent's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.msgs import RefCommand, Team
from planner.config import LimitsConfig, RulesConfig

_FOR_TEAM = {
    RefCommand.PREPARE_KICKOFF_YELLOW: ("kickoff", "yellow"),
    RefCommand.PREPARE_KICKOFF_BLUE: ("kickoff", "blue"),
    RefCommand.PREPARE_PENALTY_YELLOW: ("penalty", "yellow"),
    RefCommand.PREPARE_PENALTY_BLUE: ("penalty", "blue"),
    RefCommand.DIRECT_FREE_YELLOW: ("free_kick", "yellow"),
    RefCommand.DIRECT_FREE_BLUE: ("free_kick", "blue"),
    RefCommand.TIMEOUT_YELLOW: ("timeout", "yellow"),
    RefCommand.TIMEOUT_BLUE: ("timeout", "blue"),
    RefCommand.BALL_PLACEMENT_YELLOW: ("placement", "yellow"),
    RefCommand.BALL_PLACEMENT_BLUE: ("placement", "blue"),
}


@dataclass(frozen=True)
class RobotRules:
    """What the current command allows, per planned robot (N,).

    ``speed_cap_mps``: hard cap of the commanded speed; ``plan_speed_mps``: speed the trajectories
    are planned with; ``ball_clearance_m``: required distance robot body → ball centre (0: none);
    ``own_defense``: must stay out of our defense area; ``opp_defense_margin_m``: clearance to the
    opponent defense area; ``placement``: (x0, y0, x1, y1) corridor to keep
    ``placement_distance_m`` from, or None; ``halt``: brake and stand still.
    """

    halt: bool
    speed_cap_mps: np.ndarray
    plan_speed_mps: np.ndarray
    ball_clearance_m: np.ndarray
    own_defense: np.ndarray
    opp_defense_margin_m: float
    placement: tuple[float, float, float, float] | None
    placement_distance_m: float


def _as_command(command) -> RefCommand:
    try:
        return RefCommand(int(command))
    except ValueError:
        raise ValueError(f"referee command: unknown SSL command number {command!r}") from None


def robot_rules(command, our_team: Team, robot_ids, keeper_id: int, *, rules: RulesConfig,
                limits: LimitsConfig, defense_margin_m: float = 0.02,
                placement_target=None, ball_xy=None, avoid_ball=None,
                ball_avoid_radius_m: float = 0.05) -> RobotRules:
    """The constraints of referee ``command`` for our robots ``robot_ids`` (N,).

    ``avoid_ball`` (N,) marks robots whose goal asks to keep clear of the ball in open play
    (``ball_avoid_radius_m``); ``placement_target`` and ``ball_xy`` give the placement corridor.
    """
    if our_team not in ("blue", "yellow"):
        raise ValueError(f"our_team must be 'blue' or 'yellow', got {our_team!r}")
    cmd = _as_command(command)
    ids = np.asarray(robot_ids, dtype=int)
    n = len(ids)
    free_speed = limits.max_speed_mps
    stop_speed = rules.stop_speed_mps - rules.stop_speed_margin_mps
    stop_cap = rules.stop_speed_mps - rules.stop_speed_margin_mps / 2
    stop_ball = rules.stop_ball_distance_m + rules.stop_ball_margin_m
    opp_near = defense_margin_m + rules.opponent_defense_distance_m
    kind, team = _FOR_TEAM.get(cmd, (cmd.name.lower(), None))
    ours = team == our_team

    speed_cap = np.full(n, np.inf)
    ball = np.zeros(n)
    if avoid_ball is not None:
        ball = np.where(np.asarray(avoid_ball, bool), ball_avoid_radius_m, 0.0)
    opp_margin = defense_margin_m
    placement = None
    if cmd == RefCommand.STOP or kind == "timeout":
        speed_cap[:] = stop_cap
        ball[:] = stop_ball
        opp_margin = opp_near
    elif kind in ("free_kick", "kickoff", "penalty"):
        if ours:
            if kind == "free_kick":
                opp_margin = opp_near
        else:
            ball[:] = np.maximum(ball, stop_ball)
    elif kind == "placement" and not ours:
        speed_cap[:] = stop_cap
        ball[:] = np.maximum(ball, stop_ball)
        if placement_target is not None and ball_xy is not None:
            placement = (float(ball_xy[0]), float(ball_xy[1]), float(placement_target[0]),
                         float(placement_target[1]))
    plan_speed = np.minimum(free_speed, np.where(np.isfinite(speed_cap), stop_speed, free_speed))
    return RobotRules(
        halt=cmd == RefCommand.HALT,
        speed_cap_mps=speed_cap,
        plan_speed_mps=plan_speed,
        ball_clearance_m=ball,
        own_defense=ids != int(keeper_id),
        opp_defense_margin_m=opp_margin,
        placement=placement,
        placement_distance_m=rules.placement_distance_m + rules.stop_ball_margin_m,
    )
