"""Helpers shared by tests (on the path through pytest's ``pythonpath = ["tests"]``)."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
REFERENCE = SHARED / "reference"
SMALLSIZE = [sys.executable, "-m", "host.cli"]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nobody listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def process_sockets(pid: int | str = "self") -> tuple[list[str], list[str]]:
    """Local addresses (hex, as /proc/net shows them) of a process's listening TCP sockets and
    of all its UDP sockets."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    tcp, udp = [], []
    for table in ("tcp", "tcp6", "udp", "udp6"):
        path = Path(f"/proc/{pid}/net/{table}")
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            cols = line.split()
            if cols[9] not in inodes:
                continue
            if table.startswith("udp"):
                udp.append(cols[1])
            elif cols[3] == "0A":
                tcp.append(cols[1])
    return tcp, udp


def is_loopback_hex(addr: str) -> bool:
    """True for a /proc/net address on 127.0.0.0/8 or ::1."""
    host = addr.split(":")[0]
    if len(host) == 8:
        return host.endswith("7F")  # little-endian 127.x.x.x
    return host == "00000000000000000000000001000000"


def blob_centres(mask, min_area: float):
    """Centroids (N, 2) in pixels of the outer blobs of a binary mask with at least ``min_area``
    (findContours + moments, the fast way measured here)."""
    contours, _ = cv2.findContours(np.asarray(mask, np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_NONE)
    out = []
    for c in contours:
        m = cv2.moments(c)
        if m["m00"] >= min_area:
            out.append((m["m10"] / m["m00"], m["m01"] / m["m00"]))
    return np.array(out).reshape(-1, 2)


def remote_ports(pid: int) -> list[int]:
    """The remote ports of the established TCP connections of ``pid``."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = fd.readlink().as_posix()
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    remotes = []
    for table in ("tcp", "tcp6"):
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            cols = line.split()
            if cols[9] in inodes and cols[3] == "01":       # ESTABLISHED
                remotes.append(cols[2])
    return [int(r.rsplit(":", 1)[1], 16) for r in remotes]


def endpoint(port: int) -> str:
    """The loopback TCP endpoint of ``port``."""
    return f"tcp/127.0.0.1:{port}"


def base_env(**extra: str) -> dict[str, str]:
    """This environment without any team key or bus credentials a developer may have set, plus
    ``extra``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("SMALLSIZE_")}
    env.update(extra)
    return env


def wait_for(cond: Callable[[], bool], timeout_s: float, what: str, every_s: float = 0.02):
    """Poll ``cond`` until it is true; AssertionError naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(every_s)


class Proc:
    """One ``smallsize`` subprocess with its output in files."""

    def __init__(self, args: list[str], tmp_path: Path, name: str, env: dict[str, str]) -> None:
        self.out, self.err = tmp_path / f"{name}.out", tmp_path / f"{name}.err"
        with open(self.out, "wb") as out, open(self.err, "wb") as err:
            self.p = subprocess.Popen([*SMALLSIZE, *args], stdout=out, stderr=err, env=env)

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 15.0) -> int:
        if self.p.poll() is None:
            self.p.send_signal(sig)
        return self.p.wait(timeout=timeout_s)

    def output(self) -> str:
        return self.out.read_text() + self.err.read_text()


def port_open(port: int) -> bool:
    """Whether something accepts TCP connections on 127.0.0.1:``port`` (a router is up)."""
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nobody has bound right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def kickoff_legal(truth, kicker_team: str, side_of, circle_m: float,
                  radius_m: float) -> list[str]:
    """What breaks the kick-off positions in ``truth`` (a ``SimTruth``): a robot over the
    half-way line, a robot of the defending team (or a second of the kicking team) inside the
    centre circle. ``side_of(team)``: −1 when the team's goal is at −x."""
    wrong = []
    inside = []
    for r in truth.robots:
        if r.x_m * side_of(r.team) < -radius_m * 0.5:
            wrong.append(f"{r.team} {r.robot_id} in the other half at x {r.x_m:.2f}")
        if math.hypot(r.x_m, r.y_m) < circle_m + radius_m:
            inside.append(r)
    for r in inside:
        if r.team != kicker_team:
            wrong.append(f"{r.team} {r.robot_id} inside the centre circle")
    if sum(r.team == kicker_team for r in inside) > 1:
        wrong.append(f"{len(inside)} {kicker_team} robots inside the centre circle")
    return wrong
