"""The scenario's director: publishes its orders and referee commands when their time comes, and
records what happened (truth, detections, orders, the planner's predicted durations).

Orders go to the one team stack that runs (``team_keys``): goal orders to its planner
(``{team}/planner/goal/{id}``); velocity orders stand in for the planner, so they are re-published
on ``{team}/planner/command/{id}`` every ``repeat_ns`` to keep the radio's command fresh.
"""

from __future__ import annotations

from collections.abc import Callable

from core.bus import Bus
from core.clock import NS_PER_S
from core.keys import FieldKeys, TeamKeys
from core.msgs import DetectionFrame, GameState, RobotCommand
from sim.recording import Recording
from sim.scenario import Order, Scenario
from sim.world import SimWorld

#: ``planned(robot_id)``: (the instant the planner's last plan is for, its predicted duration of
#: the robot's current goal in s), or None before the first plan.
Planned = Callable[[int], tuple[int, float] | None]


class Director:
    """``tick(t_ns)`` once per physics step, after the sim: see the module docstring."""

    def __init__(self, bus: Bus, scenario: Scenario, world: SimWorld, team_keys: TeamKeys,
                 field_keys: FieldKeys, repeat_ns: int, planned: Planned,
                 recording: Recording | None = None) -> None:
        self.bus = bus
        self.world = world
        self.rec = recording or Recording()
        self.keys = team_keys
        self.referee_key = field_keys.referee
        self.repeat_ns = repeat_ns
        self.planned = planned
        self.pending = sorted(((round(o.at_s * NS_PER_S), i, o)
                               for i, o in enumerate(scenario.orders)), key=lambda x: x[:2])
        self.referee = sorted(((round(e.at_s * NS_PER_S), k, e)
                               for k, e in enumerate(scenario.referee)), key=lambda x: x[:2])
        self.counter = 0
        self.velocity: dict[int, Order] = {}
        self._awaiting_plan: dict[int, tuple[int, int]] = {}   # order index → (t_ns, robot id)
        self._detections = bus.queue(field_keys.detection("*"), DetectionFrame,
                                     maxlen=100_000)

    def tick(self, t_ns: int) -> None:
        while self.pending and self.pending[0][0] <= t_ns:
            _, _, order = self.pending.pop(0)
            self.rec.orders.append((t_ns / NS_PER_S, order))
            if isinstance(order.message, RobotCommand):
                self.velocity[order.id] = order
            else:
                self.velocity.pop(order.id, None)
                self.bus.publish(self.keys.goal(order.id), order.at(t_ns))
                self._awaiting_plan[len(self.rec.orders) - 1] = (t_ns, order.id)
        while self.referee and self.referee[0][0] <= t_ns:
            _, _, event = self.referee.pop(0)
            self.counter += 1
            self.rec.referee.append((t_ns / NS_PER_S, event.command))
            self.bus.publish(self.referee_key, GameState(
                t_ns=t_ns, command=event.ref_command(), command_counter=self.counter))
        if t_ns % self.repeat_ns == 0:
            for rid, order in self.velocity.items():
                self.bus.publish(self.keys.command(rid), order.at(t_ns))
        self._note_planned()
        self.rec.add_truth(self.world.truth())
        for _, frame in self._detections.drain():
            self.rec.add_detection(frame)

    def _note_planned(self) -> None:
        """Record the planner's predicted duration of each new goal at its first plan."""
        for index, (t_order, rid) in list(self._awaiting_plan.items()):
            plan = self.planned(rid)
            if plan is not None and plan[0] > t_order:
                self.rec.planned_s[index] = plan[1]
                del self._awaiting_plan[index]
