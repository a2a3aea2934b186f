"""The tracker on the bus: DetectionFrames from every camera in, the team's WorldState out."""

from __future__ import annotations

from core.bus import Bus
from core.keys import FieldKeys, TeamKeys
from core.msgs import DetectionFrame
from vision.tracker import Tracker, TrackerConfig


class TrackerNode:
    """``tick`` fuses the frames that arrived and publishes a WorldState when anything did."""

    def __init__(self, bus: Bus, team_keys: TeamKeys, cfg: TrackerConfig | None = None,
                 field_keys: FieldKeys | None = None) -> None:
        self.bus = bus
        self.tracker = Tracker(cfg)
        self._frames = bus.queue((field_keys or FieldKeys()).detection("*"), DetectionFrame,
                                 maxlen=256)
        self._world_key = team_keys.world
        self.frames_fused = 0

    def tick(self, t_ns: int) -> None:
        frames = self._frames.drain()
        for _, frame in sorted(frames, key=lambda kv: kv[1].t_capture_ns):
            self.tracker.update(frame)
        if frames:
            self.frames_fused += len(frames)
            self.bus.publish(self._world_key, self.tracker.world())
