"""The poses file of ``smallsize replay``: CSV or JSON by suffix, the records of DESIGN.md.

One record per object per frame: ``frame,t_s,kind,team,id,x_m,y_m,theta_rad,confidence`` with
``kind`` robot or ball; the ball has no team, id or heading (empty in CSV, null in JSON).
Tracked poses carry the confidence of the detection fused at that frame, 0 when the object was
only predicted there (not seen in the frame).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path

from core.clock import NS_PER_S
from core.errors import UserError
from core.msgs import DetectionFrame, WorldState

COLUMNS = ("frame", "t_s", "kind", "team", "id", "x_m", "y_m", "theta_rad", "confidence")
SUFFIXES = (".csv", ".json")


class PosesError(UserError):
    """The poses file cannot be written where asked."""


@dataclass(frozen=True)
class PoseRecord:
    frame: int
    t_s: float
    kind: str
    team: str | None
    id: int | None
    x_m: float
    y_m: float
    theta_rad: float | None
    confidence: float


def check_poses_path(path: str | Path) -> Path:
    """``path`` if its suffix names a format we write (checked before any work is done)."""
    p = Path(path)
    if p.suffix.lower() not in SUFFIXES:
        raise PosesError(f"--out {p}: the suffix must be .csv or .json")
    if not p.parent.is_dir():
        raise PosesError(f"--out {p}: no such folder {p.parent}")
    return p


def tracked_records(frame_number: int, t_s: float, world: WorldState,
                    seen: Mapping[tuple, tuple[int, float]]) -> list[PoseRecord]:
    """Records of a tracker's world at frame ``frame_number``; ``seen`` is
    ``Tracker.last_seen()`` (the confidence counts when the object was seen at ``world.t_ns``)."""
    def confidence(key: tuple) -> float:
        t_ns, conf = seen.get(key, (None, 0.0))
        return conf if t_ns == world.t_ns else 0.0

    out = [PoseRecord(frame_number, t_s, "robot", r.team, r.robot_id, r.x_m, r.y_m, r.theta_rad,
                      confidence((r.team, r.robot_id)))
           for r in sorted(world.robots, key=lambda r: (r.team, r.robot_id))]
    if world.ball is not None:
        b = world.ball
        out.append(PoseRecord(frame_number, t_s, "ball", None, None, b.x_m, b.y_m, None,
                              confidence(("ball",))))
    return out


def detection_records(frame: DetectionFrame, t0_ns: int = 0) -> list[PoseRecord]:
    """Records of one frame's raw detections (every ball candidate, no tracking)."""
    t_s = (frame.t_capture_ns - t0_ns) / NS_PER_S
    out = [PoseRecord(frame.frame_number, t_s, "robot", r.team, r.robot_id, r.x_m, r.y_m,
                      r.theta_rad, r.confidence) for r in frame.robots]
    out += [PoseRecord(frame.frame_number, t_s, "ball", None, None, b.x_m, b.y_m, None,
                       b.confidence) for b in frame.balls]
    return out


def _csv_value(v: object) -> object:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    return v


def write_poses(path: Path, records: Iterable[PoseRecord]) -> int:
    """Write the records to ``path`` (.csv or .json); returns how many."""
    rows = list(records)
    try:
        if path.suffix.lower() == ".json":
            path.write_text(json.dumps([asdict(r) for r in rows], indent=1) + "\n")
        else:
            with open(path, "w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow(COLUMNS)
                for r in rows:
                    w.writerow([_csv_value(v) for v in asdict(r).values()])
    except OSError as exc:
        raise PosesError(f"--out {path}: cannot write: {exc.strerror}") from None
    return len(rows)


def read_poses(path: str | Path) -> list[PoseRecord]:
    """Read a poses file back (for tools and tests)."""
    p = Path(path)
    if p.suffix.lower() == ".json":
        return [PoseRecord(**d) for d in json.loads(p.read_text())]
    out = []
    with open(p, newline="") as fh:
        for row in csv.DictReader(fh):
            out.append(PoseRecord(
                frame=int(row["frame"]), t_s=float(row["t_s"]), kind=row["kind"],
                team=row["team"] or None, id=int(row["id"]) if row["id"] else None,
                x_m=float(row["x_m"]), y_m=float(row["y_m"]),
                theta_rad=float(row["theta_rad"]) if row["theta_rad"] else None,
                confidence=float(row["confidence"])))
    return out
