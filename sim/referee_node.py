"""The internal referee on the bus: the simulator's truth in, GameState out on ``{field}/referee``.

Each tick rules on the newest ``SimTruth`` (``sim.referee.GameReferee``), publishes the state at
once when it changed and every ``game.repeat_s`` otherwise (as a game controller repeats its
packet), and puts the ball down by hand through ``place_ball`` when the referee asks (in the
embedded simulator a teleport; ``sim_control_placer`` does it through the sim-control queryable
for a simulator in another process). Operator commands (``command``) come from tests, or from
the UI as ``RefereeRequest`` on ``{field}/referee/operator`` (HALT, STOP, FORCE_START; anything
else is counted in ``rejected`` and logged). A request with ``restart`` starts the game over
(the UI sends it with its reset of the simulator).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

from core import codec
from core.bus import Bus, BusError
from core.clock import NS_PER_S
from core.keys import FieldKeys
from core.msgs import GameState, RefCommand, RefereeRequest, SimControl, SimTruth
from sim.referee import GameReferee

log = logging.getLogger(__name__)
#: What an operator may command the internal referee (the UI's referee panel).
OPERATOR_COMMANDS = frozenset({RefCommand.HALT, RefCommand.STOP, RefCommand.FORCE_START})


def sim_control_placer(bus: Bus, field_keys: FieldKeys) -> Callable[[float, float], None]:
    """Put the ball down through a simulator's ``sim/control`` queryable (its own process)."""
    def place(x_m: float, y_m: float) -> None:
        try:
            bus.query(field_keys.sim_control, codec.encode(SimControl(
                op="teleport_ball", x_m=x_m, y_m=y_m)), timeout_s=1.0)
        except BusError as exc:
            log.warning("referee: could not place the ball: %s", exc)
    return place


class RefereeNode:
    """Owns the internal referee's bus traffic; ``tick(t_ns)`` at the sim's truth rate."""

    def __init__(self, bus: Bus, referee: GameReferee, field_keys: FieldKeys,
                 place_ball: Callable[[float, float], None]) -> None:
        self.bus = bus
        self.referee = referee
        self.key = field_keys.referee
        self.place_ball = place_ball
        self._truth = bus.latest(field_keys.sim_truth, SimTruth)
        self._truth_key = field_keys.sim_truth
        self._requests = bus.queue(field_keys.referee_request, RefereeRequest, maxlen=16)
        self.rejected = 0
        self.restarts = 0
        self._last_truth: SimTruth | None = None
        self._repeat_ns = round(referee.cfg.repeat_s * NS_PER_S)
        self._sent_ns = -(2**62)
        self.state: GameState | None = None
        self.tick_s = 0.0

    def command(self, command: RefCommand, t_ns: int) -> None:
        """An operator's command, published at once."""
        self.referee.command(command, t_ns)
        self._publish(self.referee.state(t_ns), t_ns)

    def restart(self, t_ns: int) -> None:
        """Start the game over at ``t_ns`` (the simulator was reset): a fresh referee of the same
        rules, field and teams, whose command counter goes on from the old one's, so no stage
        takes its first command for one it saw; it starts the game on the next truth."""
        old = self.referee
        self.referee = GameReferee(old.cfg, old.g, old.robots, old.r, old.ball_r,
                                   old.goal_height_m, t0_ns=t_ns)
        self.referee.counter = old.counter
        self._last_truth = None
        self.restarts += 1
        log.info("referee: the game starts over (restart %d)", self.restarts)

    def tick(self, t_ns: int) -> None:
        start = time.perf_counter()
        for _, request in self._requests.drain():
            if request.restart:
                self.restart(t_ns)
            elif request.command in OPERATOR_COMMANDS:
                self.command(request.command, t_ns)
            else:
                self.rejected += 1
                if self.rejected == 1 or self.rejected % 100 == 0:
                    log.warning("referee: %d operator requests refused (last %s: only HALT, "
                                "STOP, FORCE_START)", self.rejected, request.command.name)
        truth = self._truth.get(self._truth_key)
        if truth is not None and truth is not self._last_truth:
            self._last_truth = truth
            decision = self.referee.update(t_ns, truth)
            if decision.place is not None:
                self.place_ball(*decision.place)
            if decision.changed or t_ns - self._sent_ns >= self._repeat_ns:
                self._publish(decision.state, t_ns)
        elif self.state is not None and t_ns - self._sent_ns >= self._repeat_ns:
            self._publish(self.referee.state(t_ns), t_ns)
        self.tick_s = time.perf_counter() - start

    def _publish(self, state: GameState, t_ns: int) -> None:
        self.state = state
        self._sent_ns = t_ns
        self.bus.publish(self.key, state)
