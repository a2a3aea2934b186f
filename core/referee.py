"""The game controller's ``Referee`` packets ↔ ``GameState``: the referee edge's codec.

The game controller sends a Referee packet on every change and about ten times a second in
between, each with the command counter of the command in force. ``CommandTracker`` keeps the
counter: a packet whose counter equals the last one repeats that command, so the command and its
timestamp stay as they were even if the packet says otherwise; stage, time left, next command and
team info are taken from every packet.

The deprecated commands are read as their present meaning: GOAL_YELLOW / GOAL_BLUE (10, 11) as
STOP, INDIRECT_FREE_YELLOW / _BLUE (14, 15) as the direct free kick of that team (the rules merged
them). Times: stage and card times in µs on the wire, seconds in GameState.
"""

from __future__ import annotations

import msgspec

from core.codec import CodecError
from core.msgs import GameState, RefCommand, RefStage, TeamInfo
from core.proto import parse
from core.proto import ssl_gc_referee_pb2 as referee_pb

Referee = referee_pb.Referee
US_PER_S = 1_000_000
MM_PER_M = 1000.0
MAX_ROBOT_ID = 15
_DEPRECATED = {10: RefCommand.STOP, 11: RefCommand.STOP,
               14: RefCommand.DIRECT_FREE_YELLOW, 15: RefCommand.DIRECT_FREE_BLUE}


def decode_referee(data: bytes) -> referee_pb.Referee:
    """Parse one datagram; CodecError when it is not a complete Referee message."""
    return parse(referee_pb.Referee, data)


def command_of(number: int) -> RefCommand:
    """Our command for an SSL command number (deprecated ones read as their present meaning)."""
    if number in _DEPRECATED:
        return _DEPRECATED[number]
    try:
        return RefCommand(number)
    except ValueError:
        raise CodecError(f"Referee: unknown command number {number}") from None


def team_info(info: referee_pb.Referee.TeamInfo) -> TeamInfo:
    """One TeamInfo with times in seconds."""
    def opt(name: str):
        return getattr(info, name) if info.HasField(name) else None

    return TeamInfo(name=info.name, score=info.score, red_cards=info.red_cards,
                    yellow_cards=info.yellow_cards,
                    yellow_card_times_s=tuple(t / US_PER_S for t in info.yellow_card_times),
                    timeouts=info.timeouts, timeout_time_s=info.timeout_time / US_PER_S,
                    goalkeeper=info.goalkeeper, foul_counter=opt("foul_counter"),
                    ball_placement_failures=opt("ball_placement_failures"),
                    can_place_ball=opt("can_place_ball"), max_allowed_bots=opt("max_allowed_bots"))


def game_state(ref: referee_pb.Referee, t_ns: int, command_t_ns: int | None = None) -> GameState:
    """A Referee packet as GameState valid at our ``t_ns``; CodecError names an unusable value."""
    try:
        pos = ref.designated_position if ref.HasField("designated_position") else None
        keepers = {team: getattr(ref, team).goalkeeper for team in ("blue", "yellow")}
        for team, keeper in keepers.items():
            if keeper > MAX_ROBOT_ID:
                raise CodecError(f"Referee: {team} goalkeeper {keeper} is not a robot id 0..15")
        return GameState(
            t_ns=int(t_ns), command=command_of(ref.command), command_counter=ref.command_counter,
            stage=RefStage(ref.stage),
            designated_x_m=pos.x / MM_PER_M if pos is not None else None,
            designated_y_m=pos.y / MM_PER_M if pos is not None else None,
            blue_on_positive_half=ref.blue_team_on_positive_half,
            goalkeeper_blue=keepers["blue"], goalkeeper_yellow=keepers["yellow"],
            command_t_ns=command_t_ns,
            stage_time_left_s=(ref.stage_time_left / US_PER_S
                               if ref.HasField("stage_time_left") else None),
            next_command=command_of(ref.next_command) if ref.HasField("next_command") else None,
            blue=team_info(ref.blue), yellow=team_info(ref.yellow),
            source=ref.source_identifier, status_message=ref.status_message)
    except (ValueError, msgspec.ValidationError) as exc:
        if isinstance(exc, CodecError):
            raise
        raise CodecError(f"Referee: {exc}") from None


def _team_info_proto(info: TeamInfo | None, keeper: int) -> referee_pb.Referee.TeamInfo:
    info = info or TeamInfo(goalkeeper=keeper)
    out = referee_pb.Referee.TeamInfo(
        name=info.name, score=info.score, red_cards=info.red_cards,
        yellow_card_times=[round(t * US_PER_S) for t in info.yellow_card_times_s],
        yellow_cards=info.yellow_cards, timeouts=info.timeouts,
        timeout_time=round(info.timeout_time_s * US_PER_S), goalkeeper=info.goalkeeper)
    for name in ("foul_counter", "ball_placement_failures", "can_place_ball", "max_allowed_bots"):
        value = getattr(info, name)
        if value is not None:
            setattr(out, name, value)
    return out


def referee_proto(state: GameState, packet_timestamp_us: int,
                  command_timestamp_us: int) -> referee_pb.Referee:
    """GameState as the Referee packet a game controller would send, with its timestamps."""
    ref = referee_pb.Referee(
        packet_timestamp=packet_timestamp_us, stage=int(state.stage), command=int(state.command),
        command_counter=state.command_counter, command_timestamp=command_timestamp_us,
        yellow=_team_info_proto(state.yellow, state.goalkeeper_yellow),
        blue=_team_info_proto(state.blue, state.goalkeeper_blue),
        blue_team_on_positive_half=state.blue_on_positive_half)
    if state.stage_time_left_s is not None:
        ref.stage_time_left = round(state.stage_time_left_s * US_PER_S)
    if state.designated_x_m is not None and state.designated_y_m is not None:
        ref.designated_position.x = state.designated_x_m * MM_PER_M
        ref.designated_position.y = state.designated_y_m * MM_PER_M
    if state.next_command is not None:
        ref.next_command = int(state.next_command)
    if state.source:
        ref.source_identifier = state.source
    if state.status_message:
        ref.status_message = state.status_message
    return ref


class CommandTracker:
    """Keeps the command in force across repeated packets (see the module docstring)."""

    def __init__(self) -> None:
        self.state: GameState | None = None
        self.commands = 0          # distinct commands seen (counter changes)

    def update(self, new: GameState) -> tuple[GameState, bool]:
        """The GameState to publish for packet ``new``, and whether it carries a new command."""
        old = self.state
        fresh = old is None or new.command_counter != old.command_counter
        if not fresh:
            new = msgspec.structs.replace(new, command=old.command, command_t_ns=old.command_t_ns)
        else:
            self.commands += 1
        self.state = new
        return new, fresh
