"""Generate the hex test vectors of ``docs/radio-protocol.md``: ``python -m radio.vectors``.

Prints Markdown tables; ``tests/test_packet.py`` parses the tables back out of the document and
checks that the codec reproduces every row byte for byte, so the document cannot drift.
"""

from __future__ import annotations

from core.packet import NONCE_UNBOUND, Telemetry, WheelPacket, encode_telemetry, encode_wheels

TEST_KEY = bytes(range(16))
TEST_NONCE = 0x1A2B3C4D

_BASE_WHEELS = dict(team="yellow", robot_id=5, seq=0x1234, host_time_ms=123456789,
                    wheel_speeds_radps=(1.0, -2.5, 12.34, -0.01), kick_speed_mps=4.5,
                    dribbler_pct=80.0)
_BASE_TELEMETRY = dict(team="blue", robot_id=11, last_seq=0xBEEF, robot_time_ms=3_000_000_000,
                       wheel_speeds_radps=(-100.0, 0.5, 99.99, -0.07), battery_mv=15870)
_WHEEL_FLAGS = ("dribbler", "kick_armed", "chip", "halt")
_STATUS_FLAGS = ("ball_in_dribbler", "kicker_charged", "watchdog_tripped", "halted")


def _flag_kwargs(names: tuple[str, ...], bits: int) -> dict[str, bool]:
    return {name: bool(bits >> i & 1) for i, name in enumerate(names)}


def wheel_vectors() -> list[tuple[str, WheelPacket, bytes | None, int]]:
    """(name, packet, key, nonce) for every vector: 16 flag combinations of v1, v2 ones (tagged
    over a boot nonce, and one over the unbound nonce 0 that no robot accepts), edge cases."""
    out: list[tuple[str, WheelPacket, bytes | None, int]] = [
        (f"W{bits:02d}", WheelPacket(**_BASE_WHEELS, **_flag_kwargs(_WHEEL_FLAGS, bits)), None, 0)
        for bits in range(16)]
    for i, bits in enumerate((0x0, 0x5, 0xA, 0xF)):
        out.append((f"WT{i}", WheelPacket(**_BASE_WHEELS, **_flag_kwargs(_WHEEL_FLAGS, bits)),
                     TEST_KEY, TEST_NONCE))
    blue0 = WheelPacket(team="blue", robot_id=0, seq=0, host_time_ms=0,
                        wheel_speeds_radps=(0.0, 0.0, 0.0, 0.0))
    clamp = WheelPacket(team="blue", robot_id=15, seq=0x1_0007, host_time_ms=2**32 + 1000,
                        wheel_speeds_radps=(400.0, -400.0, 327.674, -1e9), kick_speed_mps=30.0,
                        dribbler_pct=150.0, halt=True)
    out += [("WE0", blue0, None, 0), ("WE1", clamp, None, 0),
            ("WT4", clamp, TEST_KEY, 0xFFFF_FFFF), ("WT5", clamp, TEST_KEY, 1),
            ("WU0", WheelPacket(**_BASE_WHEELS), TEST_KEY, NONCE_UNBOUND)]
    return out


def telemetry_vectors() -> list[tuple[str, Telemetry, bytes | None]]:
    """(name, telemetry, key) for the 16 status-flag combinations of v1, a clamping case, and
    v2 (keyed) ones with boot nonces."""
    out: list[tuple[str, Telemetry, bytes | None]] = [
        (f"T{bits:02d}", Telemetry(**_BASE_TELEMETRY, **_flag_kwargs(_STATUS_FLAGS, bits)), None)
        for bits in range(16)]
    clamp = dict(team="yellow", robot_id=15, last_seq=0x1_0001, robot_time_ms=2**32 + 1,
                 wheel_speeds_radps=(1e9, -1e9, 0, 0), battery_mv=70000)
    out.append(("TE0", Telemetry(**clamp), None))
    out += [("TK0", Telemetry(**_BASE_TELEMETRY, boot_nonce=TEST_NONCE), TEST_KEY),
            ("TK1", Telemetry(**_BASE_TELEMETRY, **_flag_kwargs(_STATUS_FLAGS, 0xF),
                              boot_nonce=1), TEST_KEY),
            ("TK2", Telemetry(**clamp, boot_nonce=0xFFFF_FFFF), TEST_KEY)]
    return out


def _num(x: float) -> str:
    return f"{x:g}"


def render() -> str:
    """The vector section of docs/radio-protocol.md, as Markdown."""
    lines = [f"Test key (hex, 16 bytes): `{TEST_KEY.hex()}`", "",
             "| name | team | id | seq | host_ms | wheels_radps | kick_mps | dribbler_pct "
             "| flags | key | nonce | packet (hex) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, p, key, nonce in wheel_vectors():
        bits = sum(1 << i for i, f in enumerate(_WHEEL_FLAGS) if getattr(p, f))
        lines.append(
            f"| {name} | {p.team} | {p.robot_id} | {p.seq} | {p.host_time_ms} "
            f"| {' '.join(_num(w) for w in p.wheel_speeds_radps)} | {_num(p.kick_speed_mps)} "
            f"| {_num(p.dribbler_pct)} | 0x{bits:X} | {'test' if key else 'none'} "
            f"| {f'0x{nonce:08X}' if key else '-'} | `{encode_wheels(p, key, nonce).hex()}` |")
    lines += ["", "| name | team | id | last_seq | robot_ms | wheels_radps | battery_mv | status "
                  "| key | nonce | packet (hex) |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, t, key in telemetry_vectors():
        bits = sum(1 << i for i, f in enumerate(_STATUS_FLAGS) if getattr(t, f))
        lines.append(
            f"| {name} | {t.team} | {t.robot_id} | {t.last_seq} | {t.robot_time_ms} "
            f"| {' '.join(_num(w) for w in t.wheel_speeds_radps)} | {t.battery_mv} "
            f"| 0x{bits:X} | {'test' if key else 'none'} "
            f"| {f'0x{t.boot_nonce:08X}' if key else '-'} | `{encode_telemetry(t, key).hex()}` |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(render())
