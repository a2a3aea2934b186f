"""Bus authentication and access control (issue 11 §6): Zenoh user/password and ACL from the bus
config; with ``config/distributed-auth.toml`` a session without credentials cannot join, and an
identity may write commands, wheel packets, the referee and sim control only if the access rules
name it. Tested on the real processes (``router``, ``sim serve``, ``radio``) and test sessions."""

from __future__ import annotations

import os
import secrets
import signal
import socket
import threading
import time
from pathlib import Path

import msgspec
import pytest
from support import REPO, base_env, endpoint, free_port, wait_for

from control.config import RobotConfig
from control.kinematics import WheelLayout
from core import codec, packet
from core.bus import (
    CREDENTIALS_ENV,
    HOST_ENDPOINT,
    Bus,
    BusAuthConfig,
    BusConfig,
    BusError,
    access_control,
    part_config,
    router_config,
    zenoh_config,
)
from core.config import ConfigError
from core.keys import FieldKeys, TeamKeys
from core.msgs import GameState, RefCommand, RobotCommand, SimControl, SimControlReply, SimTruth
from host.config import load_stack

PROFILE = REPO / "config" / "distributed-auth.toml"
USERS = ("router", "sim", "radio", "planner", "operator", "ui", "referee")
TEAM = TeamKeys("blue")
FIELD = FieldKeys()
OMEGA_RADPS = 5.0


def credentials(tmp_path: Path, users=USERS, mode: int = 0o600) -> tuple[Path, dict[str, str]]:
    pw = {u: secrets.token_urlsafe(18) for u in users}
    path = tmp_path / "bus-credentials"
    path.write_text("".join(f"{u}:{p}\n" for u, p in pw.items()))
    path.chmod(mode)
    return path, pw


def session(port: int, path: Path | None, user: str = "", password_file: Path | None = None):
    """A client session of this test on the router at ``port`` (``path`` None: no credentials)."""
    cfg = load_stack([str(PROFILE)], [f'bus.connect=["{endpoint(port)}"]'])
    if path is None:
        cfg = msgspec.structs.replace(cfg.bus, auth=BusAuthConfig())
    else:
        cfg = msgspec.structs.replace(cfg.bus, auth=msgspec.structs.replace(
            cfg.bus.auth, credentials_file=str(password_file or path), user=user))
    return Bus(cfg)


# --- the config side ---------------------------------------------------------------------------

def test_auth_config_becomes_zenoh_usrpwd_and_acl(tmp_path):
    path, pw = credentials(tmp_path)
    auth = BusAuthConfig(enabled=True, credentials_file=str(path))
    client = zenoh_config(BusConfig(mode="client", listen=(), auth=auth), identity="radio")
    assert client["transport"]["auth"]["usrpwd"] == {"user": "radio", "password": pw["radio"]}
    assert "access_control" not in client                 # a client enforces nothing itself
    router = zenoh_config(BusConfig(mode="router", auth=auth), identity="router")
    usrpwd = router["transport"]["auth"]["usrpwd"]
    assert usrpwd["dictionary_file"] == str(path.resolve()) and usrpwd["user"] == "router"
    acl = router["access_control"]
    assert acl["enabled"] and acl["default_permission"] == "allow"
    denied = {s["id"]: set(s["usernames"]) for s in acl["subjects"]}
    assert denied["not-wheels-writers"] == set(USERS) - {"radio"}
    assert denied["not-commands-writers"] == set(USERS) - {"planner"}
    assert denied["not-referee-writers"] == set(USERS) - {"referee"}
    assert denied["not-sim_control-writers"] == set(USERS) - {"operator", "ui"}
    rules = {r["id"]: r for r in acl["rules"]}
    assert rules["no-wheels"]["key_exprs"] == ["**/radio/wheels/*"]
    assert rules["no-sim_control"]["messages"] == ["query"]
    assert all(r["permission"] == "deny" and r["flows"] == ["ingress"] for r in acl["rules"])
    # an identity named in the profile wins over the command's role
    named = zenoh_config(BusConfig(auth=msgspec.structs.replace(auth, user="ui")), "radio")
    assert named["transport"]["auth"]["usrpwd"]["user"] == "ui"
    # every user a writer of everything: no rule, and no ACL switched on
    assert not access_control(BusConfig().access, ["host"])["enabled"]


def test_the_profile_makes_clients_of_one_router():
    bus = load_stack([str(PROFILE)]).bus
    assert bus.auth.enabled and not bus.auth.credentials_file     # the secret is not in git
    assert bus.mode == "client" and bus.listen == () and bus.connect == (HOST_ENDPOINT,)
    assert part_config(bus) == bus
    router = router_config(bus)               # the same profile: the router does not dial itself
    assert router.mode == "router" and router.listen == (HOST_ENDPOINT,) and router.connect == ()


def test_auth_errors_name_the_problem_never_a_password(tmp_path, monkeypatch):
    path, pw = credentials(tmp_path)
    monkeypatch.delenv(CREDENTIALS_ENV, raising=False)
    cases = {
        "not set": BusAuthConfig(enabled=True),
        "no line for user 'vision'": BusAuthConfig(enabled=True, credentials_file=str(path),
                                                   user="vision"),
        "No such file": BusAuthConfig(enabled=True, credentials_file=str(tmp_path / "missing")),
    }
    for words, auth in cases.items():
        with pytest.raises(BusError, match=words):
            zenoh_config(BusConfig(auth=auth), "radio")
    with pytest.raises(BusError, match="no role"):
        zenoh_config(BusConfig(auth=BusAuthConfig(enabled=True, credentials_file=str(path))))
    monkeypatch.setenv(CREDENTIALS_ENV, str(path))            # the profile's way: the env var
    assert zenoh_config(BusConfig(auth=BusAuthConfig(enabled=True)), "sim")["transport"]
    path.chmod(0o644)
    with pytest.raises(BusError, match="chmod 600"):
        zenoh_config(BusConfig(auth=BusAuthConfig(enabled=True)), "sim")
    path.chmod(0o600)
    for bad in ("# a comment", "sim pw", "Sim:pw", "sim:", "sim:two words", "radio:x\nradio:y"):
        path.write_text(f"router:{pw['router']}\n{bad}\n")
        with pytest.raises(BusError, match=r"line [23]") as info:
            zenoh_config(BusConfig(auth=BusAuthConfig(enabled=True)), "router")
        assert pw["router"] not in str(info.value)
    with pytest.raises(ConfigError, match=r"bus\.access\.wheels"):
        load_stack((), ['bus.access.wheels=["Radio Process"]'])
    with pytest.raises(ConfigError, match=r"bus\.auth\.user"):
        load_stack((), ['bus.auth.user="../x"'])


def test_the_password_is_not_kept_on_the_bus_object(tmp_path):
    path, pw = credentials(tmp_path)
    port = free_port()
    cfg = BusConfig(mode="router", listen=(endpoint(port),),
                    auth=BusAuthConfig(enabled=True, credentials_file=str(path)))
    with Bus(cfg, identity="router") as router:
        assert pw["router"] not in repr(router.zenoh_config)
        assert router.zenoh_config["transport"]["auth"]["usrpwd"]["password"] == "<redacted>"


# --- the processes -----------------------------------------------------------------------------

def accepts(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def spin() -> RobotCommand:
    """A spin command stamped now on the monotonic clock the radio judges its age by."""
    return RobotCommand(t_ns=time.monotonic_ns(), robot_id=0, vx_mps=0.0, vy_mps=0.0,
                        omega_radps=OMEGA_RADPS)


def wheels_packet(seq: int, omega: float) -> bytes:
    w = WheelLayout.from_config(RobotConfig()).wheel_speeds([0.0, 0.0, omega])
    return packet.encode_wheels(packet.WheelPacket(
        team="blue", robot_id=0, seq=seq, host_time_ms=seq,
        wheel_speeds_radps=tuple(float(x) for x in w)))


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_only_credentialed_identities_reach_the_robots(procs, tmp_path):
    path, pw = credentials(tmp_path)
    env = base_env(**{CREDENTIALS_ENV: str(path)})
    port = free_port()
    common = ["--config", str(PROFILE), "--duration", "90", "--set", "team.robot_ids=[0]"]
    router = procs(["router", *common, "--set", f'bus.listen=["{endpoint(port)}"]',
                    "--set", "bus.connect=[]"], "router", env)
    wait_for(lambda: router.p.poll() is not None or accepts(port), 30, "the router to listen")
    parts = ["--set", f'bus.connect=["{endpoint(port)}"]']   # clients: they need the router up
    sim = procs(["sim", "serve", *common, *parts, "--set", "realism=none",
                 "--set", "sim_io.truth_rate_hz=200"], "sim", env)
    radio = procs(["radio", *common, *parts], "radio", env)

    def opened(user: str, **kw) -> Bus:
        deadline = time.monotonic() + 30
        while True:                                        # the router may still be starting
            try:
                return session(port, path, user, **kw)
            except BusError:
                if time.monotonic() > deadline or router.p.poll() is not None:
                    raise
                time.sleep(0.2)

    observer = opened("operator")
    planner = opened("planner")
    buses = [observer, planner]
    truth = observer.latest(FIELD.sim_truth, SimTruth)
    stop = threading.Event()

    def omega() -> float | None:
        now = truth.get(FIELD.sim_truth)
        return None if now is None else now.robots[0].omega_radps

    def spinning() -> bool:
        w = omega()
        return w is not None and abs(w - OMEGA_RADPS) < 0.2 * OMEGA_RADPS

    def still() -> bool:
        w = omega()
        return w is not None and abs(w) < 0.05

    try:
        wait_for(lambda: truth.get(FIELD.sim_truth) is not None, 30,
                 "sim truth through the router (operator may subscribe)")
        assert not spinning()

        # no credentials, or a wrong password: no session at all — it can neither publish
        # nor subscribe
        with pytest.raises(BusError):
            session(port, None)
        wrong = tmp_path / "wrong"
        wrong.write_text(f"planner:{pw['planner']}x\n")
        wrong.chmod(0o600)
        with pytest.raises(BusError):
            session(port, path, "planner", password_file=wrong)
        # a peer without credentials opens, but is never admitted: its commands go nowhere and
        # it hears nothing
        with Bus(BusConfig(connect=(endpoint(port),))) as outsider:
            heard = outsider.queue(FIELD.sim_truth, None)
            for _ in range(30):
                outsider.publish(TEAM.command(0), spin())
                time.sleep(0.01)
            assert heard.drain() == [] and outsider.peers() == []
        assert still(), "an unauthenticated session's commands reached the robot"

        # credentialed identities that may not write wheels, commands or sim control
        intruder = opened("referee")           # may publish the referee, none of the rest
        ui = opened("ui")                      # may control the sim, not publish the referee
        buses += [intruder, ui]
        time.sleep(0.3)
        for _ in range(40):                       # commands the radio would convert
            intruder.publish(TEAM.command(0), spin())
            time.sleep(0.01)
        assert still(), "commands of a non-writer reached the robot"
        for seq in range(40):                     # valid packets, newer than the radio's
            intruder.put(TEAM.wheels(0), wheels_packet(20_000 + seq, OMEGA_RADPS))
            time.sleep(0.01)
        assert still(), "wheel packets of a non-writer reached the robot"
        with pytest.raises(BusError, match="no answer"):          # sim control: denied
            intruder.query(FIELD.sim_control, codec.encode(SimControl(op="pause")), 1.0)
        # a wildcard query is not what the rule names, so it reaches the sim: the node refuses
        # every key but its exact one
        wild = codec.decode(SimControlReply, intruder.query(
            f"{FIELD.prefix}/sim/*", codec.encode(SimControl(op="pause")), 3.0)[0])
        assert not wild.ok and "exactly" in wild.error

        # the writers the rules name get through: the planner's commands drive the robot ...
        def plan() -> None:
            while not stop.wait(0.01):
                planner.publish(TEAM.command(0), spin())

        threading.Thread(target=plan, daemon=True).start()
        wait_for(spinning, 20, "the planner's commands to drive the robot")
        # ... a referee HALT from an identity that may not publish it changes nothing ...
        ui.publish(FIELD.referee, GameState(t_ns=0, command=RefCommand.HALT))
        time.sleep(0.4)
        assert spinning(), "a referee HALT from a non-referee identity reached the radio"
        # ... the referee identity's does, and the ui identity may control the sim
        intruder.publish(FIELD.referee, GameState(t_ns=0, command=RefCommand.HALT))
        wait_for(still, 10, "the referee identity's HALT to stop the robot")
        intruder.publish(FIELD.referee, GameState(t_ns=0, command=RefCommand.FORCE_START))
        wait_for(spinning, 10, "the robot to spin again after FORCE_START")
        reply = codec.decode(SimControlReply, ui.query(
            FIELD.sim_control, codec.encode(SimControl(op="pause")), 3.0)[0])
        assert reply.ok and reply.paused
    finally:
        stop.set()
        for bus in buses:
            bus.close()
    for proc in (radio, sim, router):
        assert proc.stop(signal.SIGTERM) == 0, proc.output()
    texts = "".join(p.output() for p in (router, sim, radio))
    assert not any(p in texts for p in pw.values())
    assert os.stat(path).st_mode & 0o077 == 0
