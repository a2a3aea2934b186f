"""Strict config loading: defaults in code, profiles and --set on top, errors name key and file."""

from __future__ import annotations

import pytest

from control.config import RobotConfig
from core.config import ConfigError, load, parse_override


def test_defaults_come_from_code():
    assert load(RobotConfig) == RobotConfig()


def test_profile_then_set_override_in_order(tmp_path):
    profile = tmp_path / "robot.toml"
    profile.write_text("wheel_radius_m = 0.03\n[pid]\nkp = 2.0\nti_s = 0.5\n")
    cfg = load(RobotConfig, [profile], ["pid.kp=3.5", "wheel_angles_deg=[30, 150, 270]"])
    assert cfg.wheel_radius_m == 0.03
    assert cfg.pid.kp == 3.5
    assert cfg.pid.ti_s == 0.5
    assert cfg.wheel_angles_deg == (30.0, 150.0, 270.0)
    assert cfg.pid.td_s == RobotConfig().pid.td_s


def test_unknown_key_names_key_and_file(tmp_path):
    profile = tmp_path / "typo.toml"
    profile.write_text("[pid]\nkpp = 2.0\n")
    with pytest.raises(ConfigError) as err:
        load(RobotConfig, [profile])
    assert str(profile) in str(err.value)
    assert "pid.kpp" in str(err.value)


def test_wrong_type_names_key_and_file(tmp_path):
    good = tmp_path / "a.toml"
    good.write_text("wheel_radius_m = 0.03\n")
    bad = tmp_path / "b.toml"
    bad.write_text('[pid]\nkp = "high"\n')
    with pytest.raises(ConfigError) as err:
        load(RobotConfig, [good, bad])
    assert str(bad) in str(err.value)
    assert str(good) not in str(err.value)
    assert "pid.kp" in str(err.value)


def test_set_errors_name_the_override():
    with pytest.raises(ConfigError, match=r"--set pid\.kp.*pid\.kp"):
        load(RobotConfig, overrides=["pid.kp=loud"])
    with pytest.raises(ConfigError, match=r"KEY\.PATH=VALUE"):
        load(RobotConfig, overrides=["pid.kp"])


def test_toml_syntax_error_names_file(tmp_path):
    broken = tmp_path / "broken.toml"
    broken.write_text("[pid\nkp = 1\n")
    with pytest.raises(ConfigError, match=r"broken\.toml: invalid TOML"):
        load(RobotConfig, [broken])


def test_missing_profile_names_file(tmp_path):
    with pytest.raises(ConfigError, match=r"nope\.toml: no such file"):
        load(RobotConfig, [tmp_path / "nope.toml"])


def test_override_values_are_toml_or_plain_strings():
    assert parse_override("a.b=3") == (["a", "b"], 3)
    assert parse_override("a=true") == (["a"], True)
    assert parse_override("a=[1, 2]") == (["a"], [1, 2])
    assert parse_override("a=tcp/127.0.0.1:7447") == (["a"], "tcp/127.0.0.1:7447")
