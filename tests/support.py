"""Helpers shared by tests (on the path through pytest's ``pythonpath = ["tests"]``)."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
REFERENCE = SHARED / "reference"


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


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nobody has bound right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
