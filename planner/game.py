"""The game as one team sees it: the referee's command, whose restart it is, and whether the ball
is in play yet. Pure: time and the ball come in as arguments.

The game controller keeps a restart command (DIRECT_FREE_X, NORMAL_START after a PREPARE_X) in
force after the kick is taken; the teams tell for themselves that the ball is in play: it moved
``in_play_distance_m`` (0.05 m, SSL rules) from where it lay when the command came, or the restart
ran out of time. From then on the game runs as under FORCE_START, for the play layer and for the
planner's rules (``rules_command``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from core.clock import NS_PER_S
from core.msgs import GameState, RefCommand, Team, TeamInfo


class Situation(Enum):
    """What the game asks of the robots now."""

    HALT = "halt"
    STOP = "stop"
    TIMEOUT = "timeout"
    KICKOFF_PREP = "kickoff_prep"
    KICKOFF = "kickoff"
    FREE_KICK = "free_kick"
    PENALTY_PREP = "penalty_prep"
    PENALTY = "penalty"
    PLACEMENT = "placement"
    RUNNING = "running"


_TEAM_COMMANDS: dict[RefCommand, tuple[Situation, Team]] = {
    RefCommand.PREPARE_KICKOFF_YELLOW: (Situation.KICKOFF_PREP, "yellow"),
    RefCommand.PREPARE_KICKOFF_BLUE: (Situation.KICKOFF_PREP, "blue"),
    RefCommand.PREPARE_PENALTY_YELLOW: (Situation.PENALTY_PREP, "yellow"),
    RefCommand.PREPARE_PENALTY_BLUE: (Situation.PENALTY_PREP, "blue"),
    RefCommand.DIRECT_FREE_YELLOW: (Situation.FREE_KICK, "yellow"),
    RefCommand.DIRECT_FREE_BLUE: (Situation.FREE_KICK, "blue"),
    RefCommand.TIMEOUT_YELLOW: (Situation.TIMEOUT, "yellow"),
    RefCommand.TIMEOUT_BLUE: (Situation.TIMEOUT, "blue"),
    RefCommand.BALL_PLACEMENT_YELLOW: (Situation.PLACEMENT, "yellow"),
    RefCommand.BALL_PLACEMENT_BLUE: (Situation.PLACEMENT, "blue"),
}
_STARTED = {Situation.KICKOFF_PREP: Situation.KICKOFF, Situation.PENALTY_PREP: Situation.PENALTY}


@dataclass(frozen=True)
class Phase:
    """The game now, for team ``team``.

    ``ours``: the restart, placement or timeout is our team's (None when nobody's).
    ``own_side``: −1 when our goal is at −x. ``keeper``: our goalkeeper's id. ``max_robots``:
    how many robots we may have on the field (None: no limit given). ``designated``: the ball
    placement target. ``since_ns``: when this situation began. ``restart_ball``: where the ball
    lay when the restart command came (for ``ball_in_play``).
    """

    situation: Situation
    ours: bool | None
    own_side: int
    keeper: int
    max_robots: int | None = None
    designated: tuple[float, float] | None = None
    since_ns: int = 0
    restart_ball: tuple[float, float] | None = None
    command: RefCommand = RefCommand.FORCE_START

    @property
    def rules_command(self) -> RefCommand:
        """The command whose rules apply now: FORCE_START once a restart's ball is in play."""
        return RefCommand.FORCE_START if self.situation is Situation.RUNNING else self.command

    @property
    def stopped(self) -> bool:
        """True while robots must keep the STOP distances (stop, timeout, a placement)."""
        return self.situation in (Situation.STOP, Situation.TIMEOUT, Situation.PLACEMENT)


def own_side(team: Team, game: GameState | None) -> int:
    """−1 when ``team``'s goal is at −x. Without a referee, blue defends −x and yellow +x."""
    blue_positive = game.blue_on_positive_half if game is not None else False
    ours_positive = blue_positive if team == "blue" else not blue_positive
    return 1 if ours_positive else -1


def team_info(team: Team, game: GameState | None) -> TeamInfo | None:
    """Our TeamInfo in ``game`` (None if the referee sent none)."""
    if game is None:
        return None
    return game.blue if team == "blue" else game.yellow


class GameTracker:
    """Turns the referee's GameState and the ball into a ``Phase`` every tick.

    ``in_play_distance_m``: how far the ball must move for a restart to be taken;
    ``kickoff_timeout_s`` / ``free_kick_timeout_s``: after that long the restart counts as taken
    whatever the ball did (the game controller would issue FORCE_START about then).
    """

    def __init__(self, team: Team, in_play_distance_m: float = 0.05,
                 kickoff_timeout_s: float = 10.0, free_kick_timeout_s: float = 10.0) -> None:
        if team not in ("blue", "yellow"):
            raise ValueError(f"team must be 'blue' or 'yellow', got {team!r}")
        self.team = team
        self.in_play_distance_m = in_play_distance_m
        self._timeouts = {Situation.KICKOFF: kickoff_timeout_s,
                          Situation.PENALTY: kickoff_timeout_s,
                          Situation.FREE_KICK: free_kick_timeout_s}
        self._counter: int | None = None
        self._command: RefCommand | None = None
        self._prepared: tuple[Situation, bool] | None = None
        self._situation = Situation.RUNNING
        self._ours: bool | None = None
        self._since_ns = 0
        self._restart_ball: tuple[float, float] | None = None
        self._in_play = False

    def _new_command(self, command: RefCommand, t_ns: int, ball_xy) -> None:
        prepared, self._prepared = self._prepared, None
        self._restart_ball = None if ball_xy is None else (float(ball_xy[0]), float(ball_xy[1]))
        self._in_play = False
        self._since_ns = t_ns
        if command in _TEAM_COMMANDS:
            situation, team = _TEAM_COMMANDS[command]
            self._situation, self._ours = situation, team == self.team
            if situation in _STARTED:
                self._prepared = (situation, self._ours)
            return
        self._ours = None
        if command == RefCommand.HALT:
            self._situation = Situation.HALT
            self._prepared = prepared          # a HALT between PREPARE and START keeps it
        elif command == RefCommand.STOP:
            self._situation = Situation.STOP
        elif command == RefCommand.NORMAL_START and prepared is not None:
            self._situation, self._ours = _STARTED[prepared[0]], prepared[1]
        else:                                  # FORCE_START, or NORMAL_START with no prepare
            self._situation = Situation.RUNNING

    def update(self, t_ns: int, game: GameState | None, ball_xy=None) -> Phase:
        """The phase at ``t_ns`` given the newest GameState (None: no referee, the game runs)."""
        if game is None:
            command = RefCommand.FORCE_START
            if self._command is None:
                self._command = command
        else:
            command = game.command
            if game.command_counter != self._counter or command != self._command:
                self._counter = game.command_counter
                self._command = command
                self._new_command(command, t_ns, ball_xy)
        if self._situation in self._timeouts and not self._in_play:
            moved = (ball_xy is not None and self._restart_ball is not None
                     and math.dist(ball_xy, self._restart_ball) >= self.in_play_distance_m)
            if self._restart_ball is None and ball_xy is not None:
                self._restart_ball = (float(ball_xy[0]), float(ball_xy[1]))
            late = t_ns - self._since_ns >= self._timeouts[self._situation] * NS_PER_S
            self._in_play = moved or late
        situation = (Situation.RUNNING if self._in_play and self._situation in self._timeouts
                     else self._situation)
        info = team_info(self.team, game)
        keeper = 0 if game is None else (game.goalkeeper_blue if self.team == "blue"
                                         else game.goalkeeper_yellow)
        designated = None
        if game is not None and None not in (game.designated_x_m, game.designated_y_m):
            designated = (game.designated_x_m, game.designated_y_m)
        running = situation is Situation.RUNNING
        return Phase(situation=situation, ours=None if running else self._ours,
                     own_side=own_side(self.team, game), keeper=keeper,
                     max_robots=None if info is None else info.max_allowed_bots,
                     designated=designated, since_ns=self._since_ns,
                     restart_ball=self._restart_ball, command=command)
