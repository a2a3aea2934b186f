"""The root configuration of a smallsize process, assembled from each stage's own sections.

Every default lives in its stage's section; this module only puts the sections together, adds the
rules that tie sections together (how many robots a division holds, per-robot robot tables) and
loads them (defaults, then ``--config`` profiles, then ``--set``).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Annotated, Any

import msgspec
from msgspec import Meta

from control.config import RobotConfig, robot_configs
from core.bus import BusConfig
from core.config import KeyedError, Section, load
from core.geometry import Division, field
from core.keys import DEFAULT_FIELD, FieldKeys, TeamKeys
from core.msgs import RobotId, Team
from host.match_options import MatchConfig
from planner.config import PlannerConfig
from planner.play import PlayConfig
from planner.referee import RefereeConfig
from radio.config import RadioConfig
from sim.camera import SimCameraConfig
from sim.config import SimConfig
from sim.node import SimIoConfig
from sim.referee import GameConfig
from sim.sim_protocol import SimProtocolConfig
from ui.config import UiConfig
from vision.config import VisionConfig
from vision.tracker import TrackerConfig


class FieldConfig(Section, kw_only=True):
    """Which field: its division and the key prefix of its bus traffic."""

    division: Division = "B"
    prefix: str = DEFAULT_FIELD

    def check(self) -> None:
        try:
            FieldKeys(self.prefix)
        except ValueError as exc:
            raise KeyedError("prefix", str(exc)) from None


class TeamConfig(Section, kw_only=True):
    """Our team: colour, key prefix (empty: ``smallsize/{color}``) and robots on the field."""

    color: Team = "blue"
    prefix: str = ""
    robot_ids: Annotated[tuple[RobotId, ...], Meta(min_length=1)] = (0, 1, 2, 3, 4, 5)

    def check(self) -> None:
        if len(set(self.robot_ids)) != len(self.robot_ids):
            twice = sorted({i for i in self.robot_ids if self.robot_ids.count(i) > 1})
            raise KeyedError("robot_ids", f"robot ids must be distinct, {twice} appear twice")
        try:
            TeamKeys(self.color, self.prefix)
        except ValueError as exc:
            raise KeyedError("prefix", str(exc)) from None


class StackConfig(Section, kw_only=True):
    """Everything one smallsize process may be configured with.

    ``robot`` is every robot's config; ``robots`` holds per-robot tables (``[robots.3]`` with any
    ``robot`` keys) for robots that differ from it, resolved by ``robot_configs``.
    """

    bus: BusConfig = msgspec.field(default_factory=BusConfig)
    field: FieldConfig = msgspec.field(default_factory=FieldConfig)
    team: TeamConfig = msgspec.field(default_factory=TeamConfig)
    robot: RobotConfig = msgspec.field(default_factory=RobotConfig)
    robots: dict[RobotId, dict[str, Any]] = msgspec.field(default_factory=dict)
    sim: SimConfig = msgspec.field(default_factory=SimConfig)
    sim_io: SimIoConfig = msgspec.field(default_factory=SimIoConfig)
    sim_camera: SimCameraConfig = msgspec.field(default_factory=SimCameraConfig)
    sim_protocol: SimProtocolConfig = msgspec.field(default_factory=SimProtocolConfig)
    realism: str = "realistic"
    vision: VisionConfig = msgspec.field(default_factory=VisionConfig)
    tracker: TrackerConfig = msgspec.field(default_factory=TrackerConfig)
    planner: PlannerConfig = msgspec.field(default_factory=PlannerConfig)
    play: PlayConfig = msgspec.field(default_factory=PlayConfig)
    referee: RefereeConfig = msgspec.field(default_factory=RefereeConfig)
    game: GameConfig = msgspec.field(default_factory=GameConfig)
    radio: RadioConfig = msgspec.field(default_factory=RadioConfig)
    ui: UiConfig = msgspec.field(default_factory=UiConfig)
    match: MatchConfig = msgspec.field(default_factory=MatchConfig)

    def check(self) -> None:
        allowed = field(self.field.division).max_robots_per_team
        if len(self.team.robot_ids) > allowed:
            raise KeyedError("team.robot_ids", f"{len(self.team.robot_ids)} robots, division "
                                               f"{self.field.division} allows {allowed} per team")
        robot_configs(self.robot, self.robots, self.robots)   # a bad table raises KeyedError

    def robot_configs(self, robot_ids: Iterable[int] | None = None) -> dict[int, RobotConfig]:
        """One RobotConfig per robot id (default: ``team.robot_ids``), per-robot tables applied."""
        ids = self.team.robot_ids if robot_ids is None else robot_ids
        return robot_configs(self.robot, self.robots, ids)


def load_stack(profiles: Iterable[str] = (), overrides: Iterable[str] = ()) -> StackConfig:
    """The stack config from defaults, profiles and ``--set`` items (strict)."""
    return load(StackConfig, profiles, overrides)
