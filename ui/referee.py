"""The internal referee hook: the referee of a run with no game controller (simulation).

It holds the current ``GameState`` and publishes it on ``{field}/referee`` when the operator gives a
command and again every ``repeat_ns`` (as a game controller repeats its message), so a stage that
joins late learns the command too. The command counter counts commands, as the game controller's
does. In a simulated game the game's own internal referee (``sim.referee_node``) runs the game;
``GameRefereeLink`` then stands in for the hook behind the same two calls, sending the operator's
command to that referee, which publishes the state.
"""

from __future__ import annotations

from core.bus import Bus
from core.clock import NS_PER_S
from core.keys import FieldKeys
from core.msgs import GameState, RefCommand, RefereeRequest

REPEAT_NS = NS_PER_S // 10


class InternalReferee:
    """``command`` sets and publishes a referee command; ``tick`` repeats the current one."""

    def __init__(self, bus: Bus, field_keys: FieldKeys, repeat_ns: int = REPEAT_NS) -> None:
        self.bus = bus
        self.key = field_keys.referee
        self.repeat_ns = repeat_ns
        self.state: GameState | None = None
        self._last_wall_ns = 0

    def command(self, command: RefCommand, t_ns: int, wall_ns: int) -> GameState:
        """Give ``command`` at the stack's instant ``t_ns`` (``wall_ns``: now, for repeating)."""
        counter = 0 if self.state is None else self.state.command_counter + 1
        self.state = GameState(t_ns=t_ns, command=command, command_counter=counter)
        self._publish(wall_ns)
        return self.state

    def restart(self, t_ns: int) -> None:
        """The simulator was reset: nothing to start over (the hook holds only the operator's
        last command, which stands)."""

    def tick(self, wall_ns: int) -> None:
        """Repeat the current state when ``repeat_ns`` has passed since it was last sent."""
        if self.state is not None and wall_ns - self._last_wall_ns >= self.repeat_ns:
            self._publish(wall_ns)

    def _publish(self, wall_ns: int) -> None:
        self.bus.publish(self.key, self.state)
        self._last_wall_ns = wall_ns


class GameRefereeLink:
    """The referee panel of a game refereed by ``sim.referee_node``: ``command`` asks that referee
    (``{field}/referee/operator``); the state it then publishes reaches the page as any referee's
    does, so ``command`` returns None (nothing to show before the referee has ruled)."""

    def __init__(self, bus: Bus, field_keys: FieldKeys) -> None:
        self.bus = bus
        self.key = field_keys.referee_request

    def command(self, command: RefCommand, t_ns: int, wall_ns: int) -> None:
        self.bus.publish(self.key, RefereeRequest(t_ns=t_ns, command=command))

    def restart(self, t_ns: int) -> None:
        """The simulator was reset: the game's referee starts the game over (score, stage,
        kick-off)."""
        self.bus.publish(self.key, RefereeRequest(t_ns=t_ns, command=RefCommand.STOP,
                                                  restart=True))

    def tick(self, wall_ns: int) -> None:
        """Nothing to repeat: the game's referee repeats its own state."""
