"""Games on the embedded simulator, refereed by the internal referee: the referee's commands obeyed
(HALT, STOP, kick-off, free-kick and penalty positions, ball placement, timeout, a yellow card's
robot sent off), and whole games — blue against yellow over three
seeds, and our stack against a team that stands still.

Every run is the detections path (the sim's cameras' detections with the realistic preset's
noise, the tracker, the play layer, the planner, the radio packets, the simulated firmware) in
lock-step as fast as the machine goes. The planner and the radio run at 50 Hz and one camera
sees the whole field, which halves the cost of a simulated second; the play is the same.
"""

from __future__ import annotations

import json
import math
import subprocess
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

import msgspec
import pytest
from support import REPO, SMALLSIZE, free_port, kickoff_legal

from core.bus import Bus, host_config
from core.clock import NS_PER_S
from core.geometry import field
from core.msgs import GameState, RefCommand, SimTruth, WorldState
from host.config import load_stack
from host.games_bench import GAME_S, TEST_PROFILE, fouls, play_games
from host.match_game import internal_referee
from host.match_stack import Match, build_match, game_spawns
from host.runtime import Task
from ui.referee import GameRefereeLink

#: A game costs minutes of CPU (see docs/play.md): the module's tests get 45 minutes each (the
#: first whole-game test's set-up plays all four games, two at a time; on a loaded machine that
#: took over 25 minutes).
pytestmark = pytest.mark.timeout(2700)
FAST = list(TEST_PROFILE)
WATCH_NS = 10_000_000
SEEDS = (0, 1, 2)


@contextmanager
def game(seed: int = 0, playing: Sequence[str] = ("blue", "yellow"), overrides=(),
         half_s: float = GAME_S) -> Iterator[Match]:
    cfg = load_stack([], [f'bus.listen=["tcp/127.0.0.1:{free_port()}"]', *FAST, *overrides])
    geometry = field(cfg.field.division)
    ids = list(cfg.team.robot_ids)
    referee = internal_referee(cfg, {"blue": ids, "yellow": ids}, half_s)
    bus = Bus(host_config(cfg.bus), identity="host")
    try:
        yield build_match(cfg, game_spawns(cfg, geometry, ids), bus, playing, seed=seed,
                          referee=referee)
    finally:
        bus.close()


def watch(match: Match, each: Callable[[int, SimTruth], None]) -> None:
    """Call ``each(t_ns, truth)`` every 10 ms of the game."""
    match.loop.tasks.append(Task("watch", WATCH_NS, lambda t: each(t, match.world.truth())))


def run_until(match: Match, done: Callable[[], bool], max_s: float) -> bool:
    end = match.clock.now_ns() + round(max_s * NS_PER_S)
    while match.clock.now_ns() < end:
        match.loop.step()
        if match.clock.now_ns() % WATCH_NS == 0 and done():
            return True
    return False


def command(match: Match) -> RefCommand:
    return match.referee.referee.command_value


def speed(r) -> float:
    return math.hypot(r.vx_mps, r.vy_mps)


def force_started(match: Match, after_s: float = 1.0) -> None:
    """Skip the first kick-off (cheaper than ``running_play``): the game force-started as soon as
    the referee began it, then ``after_s`` of open play."""
    match.loop.run(NS_PER_S // 50)              # the referee's first truth: the game begins
    match.referee.command(RefCommand.FORCE_START, match.clock.now_ns())
    match.loop.run(round(after_s * NS_PER_S))


def running_play(match: Match, after_s: float = 1.5) -> None:
    """Run through the first kick-off into open play, ``after_s`` beyond its start."""
    assert run_until(match, lambda: command(match) == RefCommand.NORMAL_START, 10.0)
    match.loop.run(round(after_s * NS_PER_S))


# --- the referee's commands ------------------------------------------------------------------


def test_halt_stops_every_robot_within_2_s():
    with game() as match:
        running_play(match)
        truth = match.world.truth()
        assert max(speed(r) for r in truth.robots) > 0.5, "nobody was moving: nothing to stop"
        t_halt = match.clock.now_ns()
        match.referee.command(RefCommand.HALT, t_halt)
        moving_until = [t_halt]

        def each(t: int, truth: SimTruth) -> None:
            if max(speed(r) for r in truth.robots) > 0.02:
                moving_until[0] = t
        watch(match, each)
        match.loop.run(3 * NS_PER_S)
    stop_s = (moving_until[0] - t_halt) / NS_PER_S
    print(f"\nHALT: every robot below 0.02 m/s {stop_s:.2f} s after the command")
    assert stop_s <= 2.0


def test_stop_keeps_robots_slow_and_away_from_the_ball():
    with game() as match:
        running_play(match)
        ref = match.referee.referee
        ref.cfg = msgspec.structs.replace(ref.cfg, min_stop_s=30.0)    # this STOP lasts
        radius = match.cfg.robot.radius_m
        match.referee.command(RefCommand.STOP, match.clock.now_ns())
        match.loop.run(2 * NS_PER_S)        # the rules' grace to slow down and clear the ball
        fastest, nearest = [0.0], [math.inf]

        def each(t: int, truth: SimTruth) -> None:
            b = truth.ball
            fastest[0] = max(fastest[0], *(speed(r) for r in truth.robots))
            nearest[0] = min(nearest[0], *(math.hypot(r.x_m - b.x_m, r.y_m - b.y_m) - radius
                                           for r in truth.robots))
        watch(match, each)
        match.loop.run(4 * NS_PER_S)
        assert command(match) == RefCommand.STOP
    print(f"\nSTOP: fastest robot {fastest[0]:.2f} m/s, nearest to the ball {nearest[0]:.2f} m")
    assert fastest[0] <= 1.5
    assert nearest[0] >= 0.5


@pytest.mark.parametrize("first, blue_positive", [("blue", False), ("yellow", True)])
def test_kickoff_positions_are_legal_before_the_start(first, blue_positive):
    with game(overrides=[f'game.first_kickoff="{first}"',
                         f"game.blue_on_positive_half={str(blue_positive).lower()}"]) as match:
        ref = match.referee.referee
        assert run_until(match, lambda: command(match) == RefCommand.NORMAL_START, 10.0)
        truth = match.world.truth()
        wrong = kickoff_legal(truth, first, ref.side_of, match.geometry.center_circle_radius_m,
                              match.cfg.robot.radius_m)
        assert not wrong, wrong
        assert ref.counts["not_ready_at_start"] == 0
        assert run_until(match, lambda: ref.counts["kickoffs"] and ref._restart_in_play, 10.0), \
            "the kick-off was not taken"
        assert ref.counts["restart_timeouts"] == 0


def test_free_kick_positions_are_legal_and_the_kick_is_taken():
    with game() as match:
        ref = match.referee.referee
        running_play(match)
        spot = (1.0, -1.2)
        ref.award("free_kick", "yellow", spot, match.clock.now_ns())
        assert run_until(match, lambda: command(match) == RefCommand.DIRECT_FREE_YELLOW, 30.0)
        truth = match.world.truth()
        ball, radius = truth.ball, match.cfg.robot.radius_m
        assert math.dist((ball.x_m, ball.y_m), spot) <= ref.cfg.placement_tolerance_m
        near = [(r.robot_id, round(math.hypot(r.x_m - ball.x_m, r.y_m - ball.y_m) - radius, 2))
                for r in truth.robots if r.team == "blue"
                and math.hypot(r.x_m - ball.x_m, r.y_m - ball.y_m) - radius < 0.5]
        assert not near, f"blue robots nearer than 0.5 m to yellow's free kick: {near}"
        placed_by_yellow = ref.counts["placements"] - ref.counts["placements_failed"]
        assert run_until(match, lambda: ref._restart_in_play, 10.0), "the free kick was not taken"
        match.loop.run(2 * NS_PER_S)
        assert ref.counts["double_touch"] == 0
        assert ref.counts["restart_timeouts"] == 0
    print(f"\nfree kick: ball placed by yellow {placed_by_yellow} time(s), by hand "
          f"{ref.counts['placements_by_hand']}")



def test_our_team_places_the_ball_for_its_free_kick():
    with game() as match:
        ref = match.referee.referee
        running_play(match)
        match.world.teleport_ball(-1.0, 1.0)
        spot = (1.0, -1.0)
        ref.award("free_kick", "blue", spot, match.clock.now_ns())
        assert run_until(match, lambda: command(match) == RefCommand.BALL_PLACEMENT_BLUE, 5.0)
        t0 = match.clock.now_ns()
        assert run_until(match, lambda: command(match) != RefCommand.BALL_PLACEMENT_BLUE,
                         ref.cfg.placement_timeout_s + 1.0)
        took_s = (match.clock.now_ns() - t0) / NS_PER_S
        ball = match.world.truth().ball
        assert ref.counts["placements_failed"] == 0 and ref.counts["placements_by_hand"] == 0
        assert math.dist((ball.x_m, ball.y_m), spot) <= ref.cfg.placement_tolerance_m
    print(f"\nball placement by blue over {math.dist((-1.0, 1.0), spot):.1f} m: {took_s:.1f} s")

#: How near its goal line a keeper's centre must stand to touch the line with its body (the
#: robot's radius plus this): the tracked pose's noise and the planner's stop short of the goal.
KEEPER_ON_LINE_M = 0.02


def penalty_wrong(truth: SimTruth, kicker_team: str, keeper: int, attack: int,
                  goal_line_x: float, goal_width_m: float, radius_m: float) -> list[str]:
    """What breaks the penalty positions in ``truth`` (ball on the mark, not kicked yet): a robot
    other than the kicker and the defending keeper whose body is not 1 m behind the ball (on the
    line parallel to the goal line), a second robot of the kicking team there, the keeper not on
    its goal line between the posts. ``attack``: +1 when the kick goes toward +x."""
    b = truth.ball
    wrong = []
    defending = "yellow" if kicker_team == "blue" else "blue"
    near = [r for r in truth.robots if (r.team, r.robot_id) != (defending, keeper)
            and (r.x_m - b.x_m) * attack + radius_m > -1.0]
    if len(near) > 1 or any(r.team != kicker_team for r in near):
        wrong += [f"{r.team} {r.robot_id} at x {r.x_m:.2f}, not 1 m behind the ball at "
                  f"{b.x_m:.2f}" for r in near]
    k = next(r for r in truth.robots if (r.team, r.robot_id) == (defending, keeper))
    if abs(k.x_m - goal_line_x) > radius_m + KEEPER_ON_LINE_M or abs(k.y_m) > goal_width_m / 2:
        wrong.append(f"keeper {defending} {keeper} at ({k.x_m:.3f}, {k.y_m:.2f}), off its goal "
                     f"line x {goal_line_x}")
    return wrong


@pytest.mark.parametrize("kicker, blue_positive, blue_keeper",
                         [("blue", False, 0), ("yellow", False, 4), ("blue", True, 0)])
def test_penalty_positions_are_legal_until_the_kick_and_the_kick_goes_at_the_goal(
        kicker, blue_positive, blue_keeper):
    """Blue kicks toward +x, then toward −x with the sides swapped; yellow toward −x at blue's
    keeper 4, who starts in the field (robot 0 starts in goal): the referee names the keeper."""
    with game(overrides=[f"game.blue_on_positive_half={str(blue_positive).lower()}",
                         f"game.keeper_blue={blue_keeper}"]) as match:
        ref, g, radius = match.referee.referee, match.geometry, match.cfg.robot.radius_m
        defending = "yellow" if kicker == "blue" else "blue"
        attack = -ref.side_of(kicker)
        goal_line_x = ref.side_of(defending) * g.half_length_m
        match.loop.run(NS_PER_S // 50)
        spot = ref.penalty_mark(kicker)
        match.world.teleport_ball(*spot)              # on the mark already: no placement
        ref.award("penalty", kicker, spot, match.clock.now_ns())
        t_award = match.clock.now_ns()
        assert run_until(match, lambda: command(match) == RefCommand.NORMAL_START, 10.0)
        ready_s = (match.clock.now_ns() - t_award) / NS_PER_S
        assert ref.counts["penalties"] == 1 and ref.counts["not_ready_at_start"] == 0
        wrong = penalty_wrong(match.world.truth(), kicker, ref.keepers[defending], attack,
                              goal_line_x, g.goal_width_m, radius)
        assert not wrong, wrong
        truth = match.world.truth()
        ball_xy = (truth.ball.x_m, truth.ball.y_m)
        kicker_id = min((r for r in truth.robots if r.team == kicker),
                        key=lambda r: math.dist((r.x_m, r.y_m), ball_xy)).robot_id
        touches = {(r.team, r.robot_id): r.ball_touches for r in truth.robots}
        before_kick, kicked = [], []     # every 10 ms until the ball moved: still legal?

        def each(t: int, truth: SimTruth) -> None:
            b = truth.ball
            moved = math.dist((b.x_m, b.y_m), spot)
            if moved < ref.cfg.in_play_distance_m:
                before_kick.extend(penalty_wrong(truth, kicker, ref.keepers[defending], attack,
                                                 goal_line_x, g.goal_width_m, radius))
            elif moved >= 0.5 and not kicked:
                touched = {(r.team, r.robot_id) for r in truth.robots
                           if r.ball_touches > touches[(r.team, r.robot_id)]}
                kicked.append((t, b.x_m, b.y_m, math.hypot(b.vx_mps, b.vy_mps), touched))
        watch(match, each)
        t_start = match.clock.now_ns()
        assert run_until(match, lambda: bool(kicked), 5.0), "the penalty was not kicked"
        assert not before_kick, sorted(set(before_kick))
        t, x, y, ball_mps, touched = kicked[0]
        assert touched == {(kicker, kicker_id)}, f"kicked by {touched}, not {kicker} {kicker_id}"
        assert ball_mps > 3.0, f"a nudge, not a shot: the ball at {ball_mps:.1f} m/s"
        assert (x - spot[0]) * attack > 0.4, f"the ball went back to ({x:.2f}, {y:.2f})"
        # the ball's line from the mark meets the goal line between the posts
        y_at_goal = spot[1] + (y - spot[1]) * (goal_line_x - spot[0]) / (x - spot[0])
        assert abs(y_at_goal) < g.goal_width_m / 2, f"aimed at y {y_at_goal:.2f} on the goal line"
        assert ref.counts["double_touch"] == 0 and ref.counts["restart_timeouts"] == 0
    print(f"\npenalty {kicker}: legal {ready_s:.1f} s after the award, kicked by {kicker} "
          f"{kicker_id} {(t - t_start) / NS_PER_S:.2f} s after the start at {ball_mps:.1f} m/s, "
          f"aimed at y {y_at_goal:.2f}")


def test_a_timeout_brakes_every_robot_where_it_is():
    with game() as match:
        force_started(match, 1.5)
        assert max(speed(r) for r in match.world.truth().robots) > 0.5, "nobody was moving"
        t_timeout = match.clock.now_ns()
        match.referee.command(RefCommand.TIMEOUT_BLUE, t_timeout)   # blue's, and yellow's view
        moving_until, rest, moved = [t_timeout], {}, [0.0]

        def each(t: int, truth: SimTruth) -> None:
            if max(speed(r) for r in truth.robots) > 0.02:
                moving_until[0] = t
            if t - t_timeout >= 2 * NS_PER_S:           # from 2 s on: nobody moves
                for r in truth.robots:
                    p = rest.setdefault((r.team, r.robot_id), (r.x_m, r.y_m))
                    moved[0] = max(moved[0], math.dist(p, (r.x_m, r.y_m)))
        watch(match, each)
        match.loop.run(4 * NS_PER_S)
        assert command(match) == RefCommand.TIMEOUT_BLUE
        stop_s = (moving_until[0] - t_timeout) / NS_PER_S
        assert all(a.stop for team in match.teams.values() for a in team.play._sent.values())
    print(f"\ntimeout: every robot below 0.02 m/s {stop_s:.2f} s after the command, then moved "
          f"{moved[0] * 1000:.1f} mm at most in 2 s")
    assert stop_s <= 2.0
    assert moved[0] < 0.01


#: The time the rules give a team to take a robot off after a yellow card (s).
CARD_REMOVE_S = 10.0


def test_a_yellow_card_sends_one_robot_off_over_its_nearer_touch_line_and_the_rest_play_on():
    with game() as match:
        ref, g, radius = match.referee.referee, match.geometry, match.cfg.robot.radius_m
        force_started(match, 1.0)
        ids = sorted(r.robot_id for r in match.world.truth().robots if r.team == "blue")
        leaving = max(i for i in ids if i != ref.keepers["blue"])    # the highest field player
        start = {r.robot_id: r for r in match.world.truth().robots if r.team == "blue"}
        t_card = match.clock.now_ns()
        ref.yellow_card("blue", t_card)
        off_at, others_off, on_field = [], set(), [len(ids)]

        def each(t: int, truth: SimTruth) -> None:
            blue = [r for r in truth.robots if r.team == "blue"]
            wholly_off = {r.robot_id for r in blue if abs(r.x_m) > g.half_length_m + radius
                          or abs(r.y_m) > g.half_width_m + radius}
            others_off.update(wholly_off - {leaving})
            if leaving in wholly_off and not off_at:
                off_at.append(t)
            if off_at:
                on_field[0] = max(len(blue) - len(wholly_off), 0)
        watch(match, each)
        run_until(match, lambda: bool(off_at), CARD_REMOVE_S)
        match.loop.run(NS_PER_S)               # and it stays off while the others play on
        truth = match.world.truth()
        gone = next(r for r in truth.robots if (r.team, r.robot_id) == ("blue", leaving))
        touches = {r.robot_id: r.ball_touches for r in truth.robots if r.team == "blue"}
        assert match.referee.state.blue.max_allowed_bots == len(ids) - 1
    assert off_at, f"blue {leaving} still on the field at ({gone.x_m:.2f}, {gone.y_m:.2f})"
    off_s = (off_at[0] - t_card) / NS_PER_S
    print(f"\nyellow card: blue {leaving} wholly off the field {off_s:.1f} s after the card, at "
          f"({gone.x_m:.2f}, {gone.y_m:.2f}); blue ball touches since: "
          f"{sum(touches.values()) - sum(r.ball_touches for r in start.values())}")
    assert off_s <= CARD_REMOVE_S
    assert gone.y_m * start[leaving].y_m > 0, "not over the touch line it was nearer"
    assert abs(gone.x_m) <= ref.cfg.substitution_half_width_m   # where robots leave the field
    assert ref.counts["off_field"] == 0 and not others_off, others_off
    assert on_field[0] == len(ids) - 1
    assert sum(touches.values()) > sum(r.ball_touches for r in start.values()), \
        "blue did not touch the ball after the card"


# --- whole games -----------------------------------------------------------------------------

#: The whole games the tests below read, by the fixture that names them: (teams playing, seed).
GAMES = {"self_play": [(("blue", "yellow"), seed) for seed in SEEDS],
         "stand_still": [(("blue",), 0)]}
#: All of them together, bounded below the module's test timeout so a stuck game is named.
GAMES_TIMEOUT_S = 2400


def _print_game(key, report: dict) -> None:
    print(f"\nseed {key[1]}, {'+'.join(key[0])} playing: {report['score']}, {report['counts']}")


@pytest.fixture(scope="module")
def played(request, tmp_path_factory) -> dict:
    """Every game that the selected tests of this module read, played side by side: each is
    single-threaded, so on two cores the four take the time of two."""
    names = {n for item in request.session.items if item.path == request.path
             for n in GAMES if n in item.fixturenames}
    return play_games([g for n in GAMES if n in names for g in GAMES[n]],
                      tmp_path_factory.mktemp("games"), duration_s=GAME_S,
                      timeout_s=GAMES_TIMEOUT_S, progress=_print_game)


@pytest.fixture(scope="module")
def self_play(played) -> list[dict]:
    return [played[g] for g in GAMES["self_play"]]


@pytest.fixture(scope="module")
def stand_still(played) -> list[dict]:
    return [played[g] for g in GAMES["stand_still"]]


@pytest.mark.slow
def test_blue_against_yellow_both_score_and_neither_wins_every_seed(self_play):
    goals = {t: sum(r["score"][t] for r in self_play) for t in ("blue", "yellow")}
    assert goals["blue"] > 0 and goals["yellow"] > 0, goals
    winners = {("blue" if r["score"]["blue"] > r["score"]["yellow"] else
                "yellow" if r["score"]["yellow"] > r["score"]["blue"] else "draw")
               for r in self_play}
    assert winners != {"blue"} and winners != {"yellow"}, [r["score"] for r in self_play]


@pytest.mark.slow
def test_blue_against_yellow_no_robot_leaves_the_field_and_no_area_or_double_touch_foul(
        self_play):
    for seed, report in zip(SEEDS, self_play, strict=True):
        assert not fouls(report), f"seed {seed}: {fouls(report)}"
        assert not report["left_field"], f"seed {seed}: {report['left_field']}"


@pytest.mark.slow
def test_our_stack_beats_a_team_standing_still_by_5_goals_in_2_minutes(stand_still):
    report, = stand_still
    assert report["score"]["blue"] - report["score"]["yellow"] >= 5, report["score"]
    assert not fouls(report), fouls(report)
    assert not report["left_field"], report["left_field"]


def test_the_uis_referee_panel_reaches_the_games_referee_and_only_with_operator_commands():
    with game() as match:
        link = GameRefereeLink(match.bus, match.field_keys)   # what the UI runs in a game
        states = match.bus.latest(match.field_keys.referee, GameState)
        match.loop.run(200 * NS_PER_S // 1000)
        assert command(match) != RefCommand.HALT
        link.command(RefCommand.HALT, match.clock.now_ns(), 0)
        match.bus.put(match.field_keys.referee_request, b"\xffnot a request")
        link.command(RefCommand.NORMAL_START, match.clock.now_ns(), 0)   # not an operator's
        match.loop.run(50 * NS_PER_S // 1000)
        assert command(match) == RefCommand.HALT
        assert states.get(match.field_keys.referee).command == RefCommand.HALT
        assert match.referee.rejected == 1
        link.command(RefCommand.FORCE_START, match.clock.now_ns(), 0)
        match.loop.run(50 * NS_PER_S // 1000)
        assert states.get(match.field_keys.referee).command == RefCommand.FORCE_START


# --- the command ---------------------------------------------------------------------------------


def test_match_both_teams_plays_a_refereed_game_and_reports_it_in_json():
    port = free_port()
    out = subprocess.run([*SMALLSIZE, "match", "--both-teams", "--headless", "--duration", "2",
                          "--set", f'bus.listen=["tcp/127.0.0.1:{port}"]', *(
                              a for o in FAST for a in ("--set", o))],
                         capture_output=True, text=True, timeout=600, cwd=REPO)
    assert out.returncode == 0, out.stderr
    assert "leaked" not in out.stderr, out.stderr      # the frozen heap is freed at exit too
    lines = out.stdout.strip().splitlines()
    summary = json.loads(lines[-1])
    assert summary["playing"] == ["blue", "yellow"] and summary["t_s"] == 2.0
    assert summary["counts"]["kickoffs"] == 1 and summary["score"] == {"blue": 0, "yellow": 0}
    # the last status line, at the end of the loop: our tracker sees all twelve robots, frames
    # reach our radio, the play layer is one of the stages, the game's score and command
    status = [line for line in lines if line.startswith("smallsize match: ") and "|" in line]
    assert status, out.stdout
    parts = status[-1].removeprefix("smallsize match: ").split(" | ")
    assert parts[0].strip() == "2.0 s" and parts[1] == "12 robots seen", status[-1]
    assert parts[3].startswith("latency ") and parts[3] != "latency -", status[-1]
    assert " play " in parts[4] and " radio " in parts[4], status[-1]
    assert parts[-2] == "blue 0:0 yellow" and parts[-1] in RefCommand.__members__, status[-1]
    bad = subprocess.run([*SMALLSIZE, "match", "--referee", "nowhere", "--headless",
                          "--duration", "1", "--set", f'bus.listen=["tcp/127.0.0.1:{port}"]'],
                         capture_output=True, text=True, timeout=120, cwd=REPO)
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines() == [
        "smallsize: error: referee.listen: host 'nowhere' of 'nowhere' is not an IPv4 address"]


def test_a_game_in_frames_mode_sees_both_teams_through_one_detector():
    with game(overrides=['sim_io.camera_path="frames"']) as match:
        assert match.vision is not None and "vision" in [t.name for t in match.loop.tasks]
        worlds = {t: match.bus.latest(s.keys.world, WorldState) for t, s in match.teams.items()}
        match.loop.run(300 * NS_PER_S // 1000)
        assert match.vision.frames_detected > 0
        for team, stack in match.teams.items():   # each team's tracker fuses the one detector's
            world = worlds[team].get(stack.keys.world)
            assert world is not None and len(world.robots) == 12, stack.tracker.counts()
