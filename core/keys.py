"""The Zenoh key expressions of DESIGN.md; the only place that builds them.

``{field}`` names one real or simulated field, ``{team}`` one team stack. Prefixes are validated
once, so a key is never built from a wildcard or an empty chunk.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass

DEFAULT_FIELD = "smallsize/field"

# The chunks after a team's or field's prefix, for the keys whose writers the bus's access rules
# restrict (``writer_patterns``): one spelling shared with the key builders below.
_GOAL = "planner/goal"
_COMMAND = "planner/command"
_WHEELS = "radio/wheels"
_TELEMETRY = "radio/telemetry"
_REFEREE = "referee"
_SIM_CONTROL = "sim/control"
_OPERATOR = "operator"


def default_team_prefix(team: str) -> str:
    """The default key prefix of a team stack: ``smallsize/blue`` or ``smallsize/yellow``."""
    return f"smallsize/{team}"


def _check_prefix(prefix: str) -> str:
    chunks = prefix.split("/")
    if not prefix or any(not c or any(ch in c for ch in "*$?#") for c in chunks):
        raise ValueError(f"key prefix {prefix!r} must be '/'-separated non-empty chunks "
                         "without wildcards")
    return prefix


_ID = re.compile(r"0|[1-9][0-9]{0,8}")   # ASCII decimal, canonical (no sign, no leading zero)


@functools.lru_cache(maxsize=4096)
def key_id(key: str) -> int | None:
    """The robot or camera id at the end of a per-robot or per-camera key, or None unless the last
    chunk is a canonical ASCII decimal (``3``, not ``03``, ``+3``, ``٣`` or ``²``): only the
    spelling ``core.keys`` builds names an id, so no other key aliases a robot. Kept per key (a
    node parses the same few keys on every message; the cache is bounded whatever arrives)."""
    tail = key.rsplit("/", 1)[-1]
    return int(tail) if _ID.fullmatch(tail) else None


def camera_frame_id(key: str) -> int | None:
    """The camera id of a ``{field}/camera/{cam}/frame`` key (None if it is not one)."""
    head, _, last = key.rpartition("/")
    cam = head.rsplit("/", 1)[-1]
    return int(cam) if last == "frame" and cam.isdigit() else None


@dataclass(frozen=True)
class FieldKeys:
    """Keys of one field (shared by both teams)."""

    prefix: str = DEFAULT_FIELD

    def __post_init__(self) -> None:
        _check_prefix(self.prefix)

    def camera_frame(self, cam: int | str) -> str:
        return f"{self.prefix}/camera/{cam}/frame"

    def detection(self, cam: int | str) -> str:
        return f"{self.prefix}/vision/detection/{cam}"

    @property
    def referee(self) -> str:
        return f"{self.prefix}/{_REFEREE}"

    @property
    def referee_request(self) -> str:
        """Operator commands for a simulated game's internal referee (ui → ``sim.referee_node``)."""
        return f"{self.prefix}/{_REFEREE}/{_OPERATOR}"

    @property
    def geometry(self) -> str:
        """The field geometry and camera calibrations in use (e.g. from SSL-Vision)."""
        return f"{self.prefix}/vision/geometry"

    @property
    def sim_truth(self) -> str:
        return f"{self.prefix}/sim/truth"

    @property
    def sim_control(self) -> str:
        return f"{self.prefix}/{_SIM_CONTROL}"

    @property
    def replay_control(self) -> str:
        """Queryable of a running replay: pause, resume, seek, speed."""
        return f"{self.prefix}/replay/control"


@dataclass(frozen=True)
class TeamKeys:
    """Keys of one team stack; ``team`` is blue or yellow, the prefix defaults from it."""

    team: str
    prefix: str = ""

    def __post_init__(self) -> None:
        if self.team not in ("blue", "yellow"):
            raise ValueError(f"team must be 'blue' or 'yellow', got {self.team!r}")
        object.__setattr__(self, "prefix", _check_prefix(self.prefix
                                                         or default_team_prefix(self.team)))

    @property
    def world(self) -> str:
        return f"{self.prefix}/world"

    def goal(self, robot_id: int | str) -> str:
        return f"{self.prefix}/{_GOAL}/{robot_id}"

    def command(self, robot_id: int | str) -> str:
        return f"{self.prefix}/{_COMMAND}/{robot_id}"

    def wheels(self, robot_id: int | str) -> str:
        return f"{self.prefix}/{_WHEELS}/{robot_id}"

    def telemetry(self, robot_id: int | str) -> str:
        return f"{self.prefix}/{_TELEMETRY}/{robot_id}"

    def status(self, robot_id: int | str) -> str:
        return f"{self.prefix}/radio/status/{robot_id}"

    def plan(self, robot_id: int | str) -> str:
        """The robot's planned trajectory, sampled (planner → ui)."""
        return f"{self.prefix}/planner/plan/{robot_id}"

    @property
    def latency(self) -> str:
        """The radio's measured command latency estimate (radio → planner, ui)."""
        return f"{self.prefix}/radio/latency"

    @property
    def loop(self) -> str:
        """The team loop's stage timings and end-to-end latency (``core.msgs.LoopStats``)."""
        return f"{self.prefix}/loop/stats"

    @property
    def operator(self) -> str:
        """Operator stop / resume of this team only (ui → planner, radio)."""
        return f"{self.prefix}/{_OPERATOR}"


def writer_patterns() -> dict[str, str]:
    """Key expressions, under any field or team prefix, of what only some identities may write:
    goals, commands, wheel packets, telemetry, operator stops and the referee (puts) and sim
    control (queries)."""
    return {"goals": f"**/{_GOAL}/*", "commands": f"**/{_COMMAND}/*",
            "wheels": f"**/{_WHEELS}/*", "telemetry": f"**/{_TELEMETRY}/*",
            "operator": f"**/{_OPERATOR}", "referee": f"**/{_REFEREE}",
            "sim_control": f"**/{_SIM_CONTROL}"}
