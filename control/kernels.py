"""Compiled (numba) loops of the firmware: the receive of the unkeyed wheel packets of one radio
tick, checked, sequenced and stored for all robots in one call (``Firmware.receive_all``), and
the float PID's sample for all wheels (``control.pid.Pid.step``).

For each packet, exactly what ``Firmware.receive`` does when ``core.packet.decode_wheels``
accepts it (DESIGN.md's byte layout, little-endian): magic, version 1, CRC (computed by the
caller with ``core.packet.crc16_ccitt_false``), the team/id byte equal to the robot's (so no
reserved bit), no tag or reserved flag bit, dribbler ≤ 100 %; then the sequence check and the
stored command. A packet that fails any header check is marked for ``receive``, which names the
reason. Imported lazily (``core.jit``); compiled once and cached on disk (``cache=True``).
"""

from __future__ import annotations

from numba import njit, types

from core import packet
from core.jit import JIT_OPTIONS

_JIT = JIT_OPTIONS
_U1 = types.Array(types.uint8, 1, "C")
_RO_U1 = types.Array(types.uint8, 1, "C", readonly=True)
_RO_U2 = types.Array(types.uint8, 2, "C", readonly=True)
_RO_U16 = types.Array(types.uint16, 1, "C", readonly=True)
_RO_I1 = types.Array(types.intp, 1, "C", readonly=True)
_I1 = types.Array(types.int64, 1, "C")
_B1 = types.Array(types.boolean, 1, "C")
_I2 = types.Array(types.int64, 2, "C")
_F2 = types.Array(types.float64, 2, "C")
_i8, _f8 = types.int64, types.float64

#: Outcome codes of ``receive_plain``: a row of the firmware's counter table, or ``RECEIVE``.
RECEIVE = -1
_MAGIC, _VERSION = packet.WHEEL_MAGIC, packet.VERSION
_CRC_AT = packet.CRC_OFFSET
_NOT_PLAIN_FLAGS = 0xFF & ~(packet.FLAG_DRIBBLER | packet.FLAG_KICK_ARMED | packet.FLAG_CHIP
                            | packet.FLAG_HALT)
_DRIBBLER_MAX = packet.DRIBBLER_MAX_PCT
_WHEEL_UNITS = float(packet.WHEEL_SPEED_UNITS_PER_RADPS)
_KICK_UNITS = float(packet.KICK_SPEED_UNITS_PER_MPS)
_ARMED, _CHIP, _DRIB, _HALT = (packet.FLAG_KICK_ARMED, packet.FLAG_CHIP, packet.FLAG_DRIBBLER,
                               packet.FLAG_HALT)


@njit(_i8(_RO_U2, _RO_U16, _RO_I1, _i8, _RO_U1, _I1, _I1, _B1, _I1, _i8, _F2, _f8, _I2, _i8,
          _i8, _i8, _I1), **_JIT)
def receive_plain(raw, crc, rows, t_ns, team_id, last_seq, last_host_ms, have_seq, deadline_ns,
                  watchdog_ns, command, wheel_limit, counters, accepted, replay, stale, out):
    """Packet i (``raw[i]``, 22 bytes) to robot ``rows[i]`` (distinct, unkeyed) at ``t_ns``:
    ``out[i]`` is the counter row it was counted in (``accepted``, ``replay`` or ``stale``), or
    ``RECEIVE`` when it failed a header check and was left alone. Returns the number accepted."""
    n_wheels = command.shape[1] - 6
    n_robots = team_id.shape[0]
    if raw.shape[1] != packet.WHEEL_SIZE or crc.shape[0] != raw.shape[0] \
            or rows.shape[0] != raw.shape[0] or out.shape[0] != raw.shape[0]:
        raise ValueError("receive_plain: raw (m, 22), crc, rows and out (m,)")
    taken = 0
    for i in range(raw.shape[0]):
        b = raw[i]
        k = rows[i]
        if k < 0 or k >= n_robots:
            raise IndexError("receive_plain: robot index out of range")
        if (b[0] != _MAGIC or b[1] != _VERSION or b[2] != team_id[k]
                or (b[3] & _NOT_PLAIN_FLAGS) != 0 or b[19] > _DRIBBLER_MAX
                or (b[_CRC_AT] | (b[_CRC_AT + 1] << 8)) != crc[i]):
            out[i] = RECEIVE
            continue
        seq = b[4] | (b[5] << 8)
        host_ms = b[6] | (b[7] << 8) | (b[8] << 16) | (b[9] << 24)
        # unkeyed: a silent robot (watchdog tripped) resynchronises on any good packet
        if have_seq[k] and t_ns < deadline_ns[k]:
            ahead = (seq - last_seq[k]) % 65536
            if ahead == 0 or ahead >= 32768:            # core.packet.seq_is_newer
                code = replay if ahead == 0 else stale
                counters[code, k] += 1
                out[i] = code
                continue
        last_seq[k] = seq
        last_host_ms[k] = host_ms
        have_seq[k] = True
        deadline_ns[k] = t_ns + watchdog_ns
        flags = b[3]
        for w in range(n_wheels):                       # safety_clamp
            units = b[10 + 2 * w] | (b[11 + 2 * w] << 8)
            if units >= 32768:
                units -= 65536
            v = units / _WHEEL_UNITS
            command[k, w] = -wheel_limit if v < -wheel_limit else (
                wheel_limit if v > wheel_limit else v)
        row = command[k, n_wheels:]
        if flags & _HALT:                               # halted: actuators off
            row[:5] = 0.0
            row[5] = 1.0
        else:
            row[0] = b[18] / _KICK_UNITS
            row[1] = float(b[19])
            row[2] = 1.0 if flags & _ARMED else 0.0
            row[3] = 1.0 if flags & _CHIP else 0.0
            row[4] = 1.0 if flags & _DRIB else 0.0
            row[5] = 0.0
        counters[accepted, k] += 1
        out[i] = accepted
        taken += 1
    return taken


_F1 = types.Array(types.float64, 1, "C")
_RO_F1 = types.Array(types.float64, 1, "C", readonly=True)
_RO_F3 = types.Array(types.float64, 3, "C", readonly=True)


@njit((_RO_F3, _F2, _RO_F1, _RO_F1, _F1), **_JIT)
def pid_step(a, z, lo, hi, u):
    """One sample of ``control.pid.Pid`` for every wheel i: (f⁺, j⁺, y_prev⁺, v) = A[:, :, i] ·
    z[:, i] (each output the sum over the six state rows in order), u = clip(v, lo, hi) (NaN
    passes, as ``np.minimum``/``np.maximum``), and w = u − v kept where v was (row 3)."""
    n = z.shape[1]
    if z.shape[0] != 6 or a.shape[2] != n or lo.shape[0] != n or hi.shape[0] != n \
            or u.shape[0] != n:
        raise ValueError("pid_step: a (4, 6, n), z (6, n), lo, hi and u (n,) for n wheels")
    for i in range(n):
        z0, z1, z2, z3, z4, z5 = z[0, i], z[1, i], z[2, i], z[3, i], z[4, i], z[5, i]
        f = a[0, 0, i] * z0 + a[0, 1, i] * z1 + a[0, 2, i] * z2 + a[0, 3, i] * z3 \
            + a[0, 4, i] * z4 + a[0, 5, i] * z5
        j = a[1, 0, i] * z0 + a[1, 1, i] * z1 + a[1, 2, i] * z2 + a[1, 3, i] * z3 \
            + a[1, 4, i] * z4 + a[1, 5, i] * z5
        y = a[2, 0, i] * z0 + a[2, 1, i] * z1 + a[2, 2, i] * z2 + a[2, 3, i] * z3 \
            + a[2, 4, i] * z4 + a[2, 5, i] * z5
        v = a[3, 0, i] * z0 + a[3, 1, i] * z1 + a[3, 2, i] * z2 + a[3, 3, i] * z3 \
            + a[3, 4, i] * z4 + a[3, 5, i] * z5
        c = v if v != v else min(max(v, lo[i]), hi[i])
        z[0, i], z[1, i], z[2, i], z[3, i] = f, j, y, c - v
        u[i] = c
