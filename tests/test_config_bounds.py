"""Every config value is checked by its schema: bounds, finiteness, choices and cross-field rules
reject a bad value the same way from a profile, from --set and from code; per-robot tables."""

from __future__ import annotations

import typing
from typing import Annotated, Literal

import msgspec
import pytest

from control.config import RobotConfig, robot_configs
from core.config import ConfigError, KeyedError, Section, load, read_toml
from host.config import StackConfig, load_stack


def _walk(kind: type, prefix: str = ""):
    """(dotted key, field type) of every leaf field of a section tree."""
    for f in msgspec.structs.fields(kind):
        key = f"{prefix}{f.encode_name}"
        if isinstance(f.type, type) and issubclass(f.type, Section):
            yield from _walk(f.type, key + ".")
        else:
            yield key, f.type


def _base(kind):
    while typing.get_origin(kind) is Annotated:
        kind = typing.get_args(kind)[0]
    return kind


def _bounds(kind) -> dict[str, float]:
    out: dict[str, float] = {}
    if typing.get_origin(kind) is Annotated:
        for meta in typing.get_args(kind)[1:]:
            if isinstance(meta, msgspec.Meta):
                for name in ("gt", "ge", "lt", "le"):
                    if getattr(meta, name) is not None:
                        out[name] = getattr(meta, name)
    return out


LEAVES = list(_walk(StackConfig))
FLOATS = [(k, t) for k, t in LEAVES if _base(t) is float]
BOUNDED = [(k, t) for k, t in LEAVES if _base(t) in (float, int) and _bounds(t)]
CHOICES = [(k, t) for k, t in LEAVES if typing.get_origin(_base(t)) is Literal]


def test_the_schema_walk_sees_every_section():
    sections = {k.split(".")[0] for k, _ in LEAVES}
    assert {"bus", "field", "team", "robot", "sim", "sim_io", "sim_camera", "tracker", "planner",
            "radio"} <= sections
    assert len(FLOATS) > 100 and len(BOUNDED) > 100


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_no_float_anywhere_takes_a_non_finite_value(value):
    """The law over every float of the stack config: NaN and ±inf are refused, naming the key,
    except where the schema says infinity means "none" (``pid.ti_s``)."""
    accepted = []
    for key, _ in FLOATS:
        try:
            load_stack(overrides=[f"{key}={value}"])
        except ConfigError as exc:
            assert f"'{key}'" in str(exc) and f"--set {key}" in str(exc), str(exc)
        else:
            accepted.append(key)
    assert accepted == (["robot.pid.ti_s"] if value == "inf" else []), accepted


def test_every_bound_rejects_the_value_just_outside_it():
    tried = 0
    for key, kind in BOUNDED:
        b = _bounds(kind)
        step = 1 if _base(kind) is int else 1e-9
        outside = []
        if "gt" in b:
            outside.append(b["gt"])
        if "ge" in b:
            outside.append(b["ge"] - step)
        if "lt" in b:
            outside.append(b["lt"])
        if "le" in b:
            outside.append(b["le"] + step)
        for value in outside:
            tried += 1
            with pytest.raises(ConfigError, match=rf"key '{key}'.*got"):
                load_stack(overrides=[f"{key}={value!r}"])
    assert tried > 100


def test_choices_list_what_is_allowed():
    for key, kind in CHOICES:
        allowed = typing.get_args(_base(kind))
        with pytest.raises(ConfigError) as err:
            load_stack(overrides=[f'{key}="Zz"'])
        assert all(repr(a) in str(err.value) for a in allowed), str(err.value)


@pytest.mark.parametrize(("override", "key"), [
    ("field.division=Z", "field.division"),
    ("sim.physics.dt_s=0", "sim.physics.dt_s"),
    ("robot.radius_m=0", "robot.radius_m"),
    ("robot.radius_m=0.05", "robot.front_cut_m"),               # the front cut lies outside it
    ("robot.wheel_angles_deg=[0, 0, 0]", "robot.wheel_angles_deg"),   # a singular Jacobian
    ("robot.wheel_angles_deg=[45, 225]", "robot.wheel_angles_deg"),
    ("team.robot_ids=[99]", "team.robot_ids[0]"),
    ("team.robot_ids=[]", "team.robot_ids"),
    ("team.robot_ids=[1, 2, 1]", "team.robot_ids"),
    ("team.robot_ids=[0, 1, 2, 3, 4, 5, 6]", "team.robot_ids"),     # division B holds 6
    ("team.prefix=a/*/b", "team.prefix"),
    ("sim_io.truth_rate_hz=0", "sim_io.truth_rate_hz"),
    ("tracker.robot_pos_sigma_m=0", "tracker.robot_pos_sigma_m"),
    ("tracker.ball_pos_sigma_m=-1", "tracker.ball_pos_sigma_m"),
    ("radio.rate_hz=0", "radio.rate_hz"),
    ("bus.listen=[]", "bus.listen"),
    ("sim.seed=-1", "sim.seed"),
    ("robots.3.radius_m=0", "robots.3.radius_m"),
    ("robots.3.pid.nope=1", "robots.3.pid.nope"),
    ("robots.x.radius_m=0.08", "robots"),
    ("robots.16.radius_m=0.08", "robots"),
    ("robot.pid.tracking_time_s=1e-5", "robot.pid.tracking_time_s"),
])
def test_bad_values_name_their_key_and_source(override, key):
    with pytest.raises(ConfigError) as err:
        load_stack(overrides=[override])
    assert f"key '{key}'" in str(err.value), str(err.value)
    assert "--set" in str(err.value)


def test_sixteen_robots_fit_division_a_only_as_eleven():
    ids = ", ".join(str(i) for i in range(16))
    with pytest.raises(ConfigError, match="16 robots, division A allows 11"):
        load_stack(overrides=["field.division=A", f"team.robot_ids=[{ids}]"])
    eleven = load_stack(overrides=["field.division=A", "team.robot_ids=[0,1,2,3,4,5,6,7,8,9,10]"])
    assert len(eleven.team.robot_ids) == 11


def test_code_built_sections_meet_the_same_rules():
    with pytest.raises(KeyedError, match="'radius_m'"):
        RobotConfig(radius_m=-1.0)
    with pytest.raises(KeyedError, match="'dt_s'"):
        msgspec.structs.replace(StackConfig().sim.physics, dt_s=float("nan"))
    assert RobotConfig(radius_m=0.085).radius_m == 0.085


def test_per_robot_tables_resolve_on_top_of_the_team_config(tmp_path):
    profile = tmp_path / "fleet.toml"
    profile.write_text("[robot]\nwheel_radius_m = 0.028\n"
                       "[robots.3]\nwheel_angles_deg = [60.0, 180.0, 300.0]\n"
                       "[robots.3.pid]\nkp = 0.02\n"
                       "[robots.12]\nradius_m = 0.085\n")       # a spare, not on the field now
    cfg = load_stack([profile])
    robots = cfg.robot_configs()
    assert set(robots) == set(cfg.team.robot_ids)
    assert robots[3].wheel_angles_deg == (60.0, 180.0, 300.0) and robots[3].pid.kp == 0.02
    assert robots[3].wheel_radius_m == 0.028                  # the team's value underneath
    assert all(robots[i] is cfg.robot for i in robots if i != 3)
    assert cfg.robot_configs([12])[12].radius_m == 0.085
    with pytest.raises(KeyedError, match=r"robots\.3\.pid\.kp"):
        robot_configs(cfg.robot, {3: {"pid": {"kp": -1}}}, [3])


@pytest.mark.parametrize("content", [None, b"\x00\xff\xfe binary", b"x = [1,\n"])
def test_unreadable_profiles_are_one_error_naming_the_file(tmp_path, content):
    path = tmp_path / "profile.toml"
    if content is None:
        path.mkdir()
    else:
        path.write_bytes(content)
    with pytest.raises(ConfigError, match=rf"{path}: "):
        load_stack([path])
    with pytest.raises(ConfigError, match=rf"{path}: "):
        read_toml(path)


class Point(Section):
    x_m: float


class Shape(Section):
    points: tuple[Point, ...] = ()


def test_errors_point_into_arrays_by_index():
    with pytest.raises(ConfigError, match=r"key 'points\[1\]\.x_m': Expected `float`, got 'a'"):
        load(Shape, overrides=['points=[{x_m = 1.0}, {x_m = "a"}]'])
