"""Two Zenoh sessions talk over loopback only: no multicast scouting, no other interface."""

from __future__ import annotations

import threading
import time

import pytest
from support import is_loopback_hex, process_sockets

from core.bus import Bus, BusConfig, BusError, is_loopback_endpoint, wait_for_peers, zenoh_config
from core.codec import encode
from core.config import ConfigError, load
from core.msgs import MotionGoal, RobotCommand


def test_default_config_is_loopback_without_multicast():
    cfg = zenoh_config(BusConfig())
    assert cfg["scouting"]["multicast"]["enabled"] is False
    endpoints = cfg["listen"]["endpoints"] + cfg["connect"]["endpoints"]
    assert endpoints, "an empty listen list would let Zenoh fall back to all interfaces"
    assert all(is_loopback_endpoint(e) for e in endpoints)


# Classifier inputs only: nothing is opened on them. The wildcard ones are Zenoh's own peer
# default, which the classifier must refuse; 224.0.0.224 is Zenoh's multicast scouting group.
@pytest.mark.parametrize(("endpoint", "loopback"), [
    ("tcp/127.0.0.1:7447", True), ("tcp/127.3.2.1:1", True), ("tcp/[::1]:7447", True),
    ("tcp/0.0.0.0:7447", False), ("tcp/[::]:7447", False), ("tcp/192.0.2.5:7447", False),
    ("udp/224.0.0.224:7446", False), ("tcp/localhost:7447", True)])
def test_loopback_classifier(endpoint, loopback):
    assert is_loopback_endpoint(endpoint) is loopback


def test_two_sessions_exchange_messages_over_loopback_only(loopback_port):
    listen = f"tcp/127.0.0.1:{loopback_port}"
    a = Bus(BusConfig(listen=(listen,)))
    b = Bus(BusConfig(listen=("tcp/127.0.0.1:0",), connect=(listen,)))
    try:
        for bus in (a, b):
            assert bus.zenoh_config["scouting"]["multicast"]["enabled"] is False
            eps = bus.zenoh_config["listen"]["endpoints"] + bus.zenoh_config["connect"]["endpoints"]
            assert all(is_loopback_endpoint(e) for e in eps)
        wait_for_peers([a, b], 1)
        inbox = b.queue("test/cmd/*", RobotCommand)
        time.sleep(0.3)  # let the subscription reach the other peer
        sent = [RobotCommand(t_ns=i, robot_id=i % 4, vx_mps=0.1 * i, vy_mps=0.0, omega_radps=0.0)
                for i in range(50)]
        for msg in sent:
            a.publish(f"test/cmd/{msg.robot_id}", msg)
        deadline = time.monotonic() + 3
        got: list = []
        while len(got) < len(sent) and time.monotonic() < deadline:
            got += [m for _, m in inbox.drain()]
            time.sleep(0.01)
        assert got == sent
        tcp, udp = process_sockets()
        assert tcp and all(is_loopback_hex(x) for x in tcp), tcp
        assert not udp, f"UDP sockets open (multicast scouting?): {udp}"
    finally:
        a.close()
        b.close()


def test_settle_waits_for_local_delivery_and_decode_errors_are_counted():
    with Bus() as bus:
        latest = bus.latest("t/**", RobotCommand)
        for i in range(200):
            bus.publish(f"t/{i % 5}", RobotCommand(t_ns=i, robot_id=0, vx_mps=0.0, vy_mps=0.0,
                                                   omega_radps=0.0))
        bus.put("t/x", b"not msgpack \xc1")
        bus.settle()
        fresh = latest.take()
        assert {k: v.t_ns for k, v in fresh.items()} == {f"t/{j}": 195 + j for j in range(5)}
        assert latest.decode_errors == 1 and "t/x" in latest.last_error
        assert latest.take() == {}


def test_a_local_put_is_decoded_once_per_message_type_and_reaches_every_inbox():
    with Bus() as bus:
        queue = bus.queue("u/*", RobotCommand)
        latest = bus.latest("u/*", RobotCommand)
        raw = bus.latest("u/*", None)
        goals = bus.latest("u/*", MotionGoal)          # the same bytes, another message type
        cmd = RobotCommand(t_ns=7, robot_id=3, vx_mps=0.5, vy_mps=-0.25, omega_radps=1.0)
        bus.publish("u/3", cmd)
        (key, got), = queue.drain()
        assert key == "u/3" and got == cmd and latest.get("u/3") is got   # one decode, shared
        assert raw.get("u/3") == encode(cmd)
        assert goals.get("u/3") is None and goals.decode_errors == 1
        bus.put("u/4", b"\xc1")                        # undecodable: counted by every inbox
        assert (queue.decode_errors, latest.decode_errors, goals.decode_errors) == (1, 1, 2)
        assert queue.drain() == [] and raw.get("u/4") == b"\xc1"


def test_a_queue_wait_wakes_when_another_thread_puts_and_times_out_without():
    with Bus() as bus:
        queue = bus.queue("w/*", None)
        assert queue.wait(0.05) is False
        woke = []
        waiter = threading.Thread(target=lambda: woke.append((queue.wait(10.0),
                                                             time.monotonic())))
        waiter.start()
        time.sleep(0.2)                        # the waiter is waiting
        sent = time.monotonic()
        bus.put("w/1", b"x")
        waiter.join(5.0)
        assert woke and woke[0][0] is True and woke[0][1] - sent < 1.0
        assert queue.drain() == [("w/1", b"x")] and queue.wait(0.0) is False


def test_query_round_trip_and_timeout():
    with Bus() as bus:
        requests = bus.queryable("svc/echo")
        def serve():
            deadline = time.monotonic() + 2
            while time.monotonic() < deadline:
                for req in requests.drain():
                    req.reply(req.payload[::-1])
                    return
                time.sleep(0.005)

        t = threading.Thread(target=serve)
        t.start()
        assert bus.query("svc/echo", b"abc", timeout_s=2) == [b"cba"]
        t.join()
        with pytest.raises(BusError, match="no answer"):
            bus.query("svc/nobody", b"", timeout_s=0.2)


def test_bad_mode_is_a_clear_error():
    with pytest.raises(ConfigError, match=r"'mode'.*'peer', 'client', 'router'"):
        load(BusConfig, overrides=["mode=broker"])
    with pytest.raises(ConfigError, match=r"'mode'"):       # built in code: the same rule
        BusConfig(mode="broker")


def test_settle_waits_for_a_delivery_under_way_on_another_thread_and_is_woken_by_it():
    """A delivery notifies only while a settle waits: the settle that began during it returns
    as soon as it ends, not at its time-out."""
    with Bus() as bus:
        raw = bus.latest("w/*", None)
        entered, release, released = threading.Event(), threading.Event(), []
        store = raw._store

        def slow_store(key, value):
            entered.set()
            release.wait(5)
            released.append(time.monotonic())
            store(key, value)

        raw._store = slow_store
        publisher = threading.Thread(target=bus.put, args=("w/1", b"x"))
        publisher.start()
        assert entered.wait(5)
        threading.Timer(0.2, release.set).start()
        t0 = time.monotonic()
        bus.settle(timeout_s=5.0)
        settled = time.monotonic()
        publisher.join(5)
        assert released and settled >= released[0]      # it waited for the delivery
        assert settled - t0 < 2.0                         # and was woken, not timed out
        assert raw.get("w/1") == b"x"
