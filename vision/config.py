"""Configuration of the vision process (``[vision]`` in a profile); every default lives here once.

``source`` picks where frames come from (``vision.sources``): ``bus`` (CameraFrames from
``{field}/camera/{cam}/frame``, e.g. the simulator's), ``camera`` (a device: ``path`` is its index
or device file), ``video`` (a file), ``folder`` (images sorted by name), ``sim`` (the
simulator's renderer run in this process on the sim's truth). ``camera_id`` names the camera of a
one-camera source; ``fps`` overrides the video's rate (and gives the folder's). ``calibration`` is
a calibration TOML, ``"bus"`` for the camera models of the VisionGeometry on
``{field}/vision/geometry`` (what ``smallsize sim serve`` repeats for its rig; a file named
``bus`` is ``./bus``), or empty (pixel mode); ``colours`` a colour profile (name or file).
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec
from msgspec import Meta

from core.config import Section
from vision.detector import DetectorConfig

SourceKind = Literal["bus", "camera", "video", "folder", "sim"]


class VisionConfig(Section, kw_only=True):
    """Where the vision process reads frames, how it knows the cameras, and its detector."""

    source: SourceKind = "bus"
    path: str = ""
    camera_id: Annotated[int, Meta(ge=0)] = 0
    fps: Annotated[float, Meta(gt=0)] | None = None
    calibration: str = ""
    colours: str = "default"
    detector: DetectorConfig = msgspec.field(default_factory=DetectorConfig)
