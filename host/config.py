"""The root configuration of a smallsize process, assembled from each stage's own sections.

Every default lives in its stage's section; this module only puts the sections together and loads
them (defaults, then ``--config`` profiles, then ``--set``).
"""

from __future__ import annotations

from collections.abc import Iterable

import msgspec

from control.config import RobotConfig
from core.bus import BusConfig
from core.config import Section, load
from core.keys import DEFAULT_FIELD
from core.msgs import Team
from host.match_options import MatchConfig
from planner.config import PlannerConfig
from planner.referee import RefereeConfig
from radio.config import RadioConfig
from sim.camera import SimCameraConfig
from sim.config import SimConfig
from sim.node import SimIoConfig
from sim.sim_protocol import SimProtocolConfig
from ui.config import UiConfig
from vision.config import VisionConfig
from vision.tracker import TrackerConfig


class FieldConfig(Section, kw_only=True):
    """Which field: its division and the key prefix of its bus traffic."""

    division: str = "B"
    prefix: str = DEFAULT_FIELD


class TeamConfig(Section, kw_only=True):
    """Our team: colour, key prefix (empty: ``smallsize/{color}``) and robots on the field."""

    color: Team = "blue"
    prefix: str = ""
    robot_ids: tuple[int, ...] = (0, 1, 2, 3, 4, 5)


class StackConfig(Section, kw_only=True):
    """Everything one smallsize process may be configured with."""

    bus: BusConfig = msgspec.field(default_factory=BusConfig)
    field: FieldConfig = msgspec.field(default_factory=FieldConfig)
    team: TeamConfig = msgspec.field(default_factory=TeamConfig)
    robot: RobotConfig = msgspec.field(default_factory=RobotConfig)
    sim: SimConfig = msgspec.field(default_factory=SimConfig)
    sim_io: SimIoConfig = msgspec.field(default_factory=SimIoConfig)
    sim_camera: SimCameraConfig = msgspec.field(default_factory=SimCameraConfig)
    sim_protocol: SimProtocolConfig = msgspec.field(default_factory=SimProtocolConfig)
    realism: str = "realistic"
    vision: VisionConfig = msgspec.field(default_factory=VisionConfig)
    tracker: TrackerConfig = msgspec.field(default_factory=TrackerConfig)
    planner: PlannerConfig = msgspec.field(default_factory=PlannerConfig)
    referee: RefereeConfig = msgspec.field(default_factory=RefereeConfig)
    radio: RadioConfig = msgspec.field(default_factory=RadioConfig)
    ui: UiConfig = msgspec.field(default_factory=UiConfig)
    match: MatchConfig = msgspec.field(default_factory=MatchConfig)


def load_stack(profiles: Iterable[str] = (), overrides: Iterable[str] = ()) -> StackConfig:
    """The stack config from defaults, profiles and ``--set`` items (strict)."""
    return load(StackConfig, profiles, overrides)
