"""Where camera images come from: one interface, several sources, picked by config.

A source's ``read(timeout_s)`` returns what became available (possibly nothing) within the
timeout; ``finished`` says a finite source has nothing more; ``close`` frees it. What comes out is
``Frame`` (an image to detect in) or, from sources that detect elsewhere (SSL-Vision), a ready
``DetectionFrame``; ``vision.node.VisionNode`` handles both.

- ``VideoSource``: a video file or camera device through ``cv2.VideoCapture``.
- ``FolderSource``: the images of a folder, sorted by name.
- ``BusFrameSource``: ``CameraFrame`` messages from ``{field}/camera/{cam}/frame``.
- The sim's renderer in-process: ``sim.frames.RenderedSource`` (the sim implements this
  interface; vision never imports the sim).

Times: footage has no clock, so frame k is stamped ``start_ns + k / fps`` (fps from the video or
given); a live device is stamped on the monotonic clock when the grab returns; bus frames carry
their own capture instant.
"""

from __future__ import annotations

import collections
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from core.bus import Bus
from core.clock import NS_PER_S
from core.errors import UserError
from core.keys import FieldKeys, camera_frame_id
from core.msgs import CameraFrame, DetectionFrame

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")


class FootageError(UserError):
    """Footage that cannot be read: no such file, not a video, truncated, an empty folder."""


@dataclass(frozen=True)
class Frame:
    """One BGR image (uint8, H × W × 3) of camera ``camera_id``, mid-exposure at ``t_capture_ns``.

    ``name`` says where it came from (file name or key), for messages.
    """

    camera_id: int
    frame_number: int
    t_capture_ns: int
    image: np.ndarray
    name: str = ""


class FrameSource(Protocol):
    """What ``VisionNode`` and ``smallsize replay`` read from."""

    @property
    def finished(self) -> bool: ...

    def read(self, timeout_s: float = 0.0) -> Sequence[Frame | DetectionFrame]: ...

    def close(self) -> None: ...


def _fps(fps: float | None, where: str) -> float:
    if fps is None or not math.isfinite(fps) or fps <= 0:
        raise FootageError(f"{where}: no frame rate known; give one with --fps")
    return float(fps)


class VideoSource:
    """A video file (or, with an int ``device``, a camera) read frame by frame.

    Files: frame k is stamped ``start_ns + k / fps`` (``fps`` None: the file's own rate); a
    read that fails before the frame count the file declares is a ``FootageError`` (truncated
    or corrupt), after it the source is ``finished``. Devices: stamped with ``clock`` (ns) as
    the grab returns; a failed grab is an error. ``PacedSource`` plays a file like a camera.
    """

    def __init__(self, path: str | Path | None = None, camera_id: int = 0,
                 fps: float | None = None, start_ns: int = 0, device: int | None = None,
                 clock: Callable[[], int] = time.monotonic_ns) -> None:
        self.camera_id = camera_id
        self.clock = clock
        self._device = device is not None
        self.name = f"camera device {device}" if device is not None else str(path)
        if device is None:
            path = Path(path)  # type: ignore[arg-type]
            if not path.is_file():
                raise FootageError(f"{path}: no such video file")
        self._cap = cv2.VideoCapture(device if device is not None else str(path))
        if not self._cap.isOpened():
            self._cap.release()
            raise FootageError(f"{self.name}: cannot be opened as a video"
                               if device is None else f"{self.name}: cannot be opened")
        declared = self._cap.get(cv2.CAP_PROP_FRAME_COUNT)
        self.declared_frames = int(declared) if declared and declared > 0 else None
        own = self._cap.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps) if fps else (own if own and own > 0 else None)
        if not self._device:
            self.fps = _fps(self.fps, self.name)
        self.start_ns = int(start_ns)
        self.frames_read = 0
        self._finished = False

    @property
    def finished(self) -> bool:
        return self._finished

    def read(self, timeout_s: float = 0.0) -> list[Frame]:
        if self._finished:
            return []
        k = self.frames_read
        if self._device:
            grabbed = self._cap.grab()
            t = self.clock()
            ok, image = self._cap.retrieve() if grabbed else (False, None)
            if not ok or image is None:
                raise FootageError(f"{self.name}: no frame from the camera")
        else:
            t = self.start_ns + round(k * NS_PER_S / self.fps)
            ok, image = self._cap.read()
            if not ok or image is None:
                self._finished = True
                if self.declared_frames is not None and k < self.declared_frames:
                    raise FootageError(f"{self.name}: truncated or corrupt: frame {k} of the "
                                       f"{self.declared_frames} it declares cannot be read")
                if k == 0:
                    raise FootageError(f"{self.name}: no frame can be read")
                return []
        self.frames_read += 1
        return [Frame(self.camera_id, k, t, _bgr(image), f"{self.name} frame {k}")]

    def close(self) -> None:
        self._cap.release()


def _bgr(image: np.ndarray) -> np.ndarray:
    """8-bit 3-channel BGR from what OpenCV read (grey or BGRA become BGR)."""
    if image.dtype != np.uint8:
        image = cv2.convertScaleAbs(image, alpha=255.0 / max(float(image.max()), 1.0))
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return image


class FolderSource:
    """The images of a folder in name order; image k is stamped ``start_ns + k / fps``."""

    def __init__(self, path: str | Path, camera_id: int = 0, fps: float | None = None,
                 start_ns: int = 0) -> None:
        folder = Path(path)
        if not folder.is_dir():
            raise FootageError(f"{folder}: no such folder")
        self.files = sorted(p for p in folder.iterdir()
                            if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise FootageError(f"{folder}: no images in the folder ({', '.join(IMAGE_SUFFIXES)})")
        self.name = str(folder)
        self.camera_id = camera_id
        self.fps = _fps(fps, f"{folder} (an image folder)")
        self.start_ns = int(start_ns)
        self.declared_frames = len(self.files)
        self.frames_read = 0

    @property
    def finished(self) -> bool:
        return self.frames_read >= len(self.files)

    def read(self, timeout_s: float = 0.0) -> list[Frame]:
        if self.finished:
            return []
        k = self.frames_read
        path = self.files[k]
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise FootageError(f"{path}: not a readable image")
        self.frames_read += 1
        return [Frame(self.camera_id, k, self.start_ns + round(k * NS_PER_S / self.fps),
                      _bgr(image), str(path))]

    def close(self) -> None:
        pass


def decode_camera_frame(msg: CameraFrame) -> np.ndarray:
    """The BGR image of a ``CameraFrame``; ValueError when it is not what it says it is."""
    if msg.encoding == "bgr8":
        want = msg.width_px * msg.height_px * 3
        if len(msg.data) != want:
            raise ValueError(f"bgr8 frame of {msg.width_px}x{msg.height_px} needs {want} bytes, "
                             f"got {len(msg.data)}")
        return np.frombuffer(msg.data, np.uint8).reshape(msg.height_px, msg.width_px, 3)
    image = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"not a decodable {msg.encoding} image")
    if image.shape[:2] != (msg.height_px, msg.width_px):
        raise ValueError(f"{msg.encoding} image is {image.shape[1]}x{image.shape[0]}, the "
                         f"message says {msg.width_px}x{msg.height_px}")
    return image


class BusFrameSource:
    """``CameraFrame`` messages of ``cameras`` (None: all) from the bus, decoded.

    Frames whose key id disagrees with their camera id, or whose bytes do not decode to the
    size they claim, are rejected and counted in ``rejected`` (by reason) with the last one in
    ``last_reject``; undecodable payloads are the bus inbox's ``decode_errors``.
    """

    def __init__(self, bus: Bus, field_keys: FieldKeys | None = None,
                 cameras: Sequence[int] | None = None, maxlen: int = 64) -> None:
        keys = field_keys or FieldKeys()
        self.cameras = None if cameras is None else set(cameras)
        self._inbox = bus.queue(keys.camera_frame("*"), CameraFrame, maxlen=maxlen)
        self.rejected: collections.Counter[str] = collections.Counter()
        self.last_reject = ""

    @property
    def finished(self) -> bool:
        return False

    @property
    def decode_errors(self) -> int:
        return self._inbox.decode_errors

    @property
    def overflowed(self) -> int:
        return self._inbox.overflowed

    def read(self, timeout_s: float = 0.0) -> list[Frame]:
        items = self._inbox.drain()
        if not items and timeout_s > 0 and self._inbox.wait(timeout_s):
            items = self._inbox.drain()   # returns as a frame arrives, not after the timeout
        out = []
        for key, msg in items:
            if camera_frame_id(key) != msg.camera_id:
                self._reject("key", f"{key} carries camera {msg.camera_id}")
                continue
            if self.cameras is not None and msg.camera_id not in self.cameras:
                self._reject("camera", f"{key}: camera {msg.camera_id} is not calibrated")
                continue
            try:
                image = decode_camera_frame(msg)
            except ValueError as exc:
                self._reject("image", f"{key}: {exc}")
                continue
            out.append(Frame(msg.camera_id, msg.frame_number, msg.t_capture_ns, image, key))
        return out

    def _reject(self, reason: str, detail: str) -> None:
        self.rejected[reason] += 1
        self.last_reject = detail

    def close(self) -> None:
        pass


def footage_source(path: str | Path, camera_id: int = 0, fps: float | None = None,
                   start_ns: int = 0) -> VideoSource | FolderSource:
    """A folder of images or a video file, by what ``path`` is."""
    p = Path(path)
    if p.is_dir():
        return FolderSource(p, camera_id, fps, start_ns)
    if not p.exists():
        raise FootageError(f"{p}: no such file or folder")
    return VideoSource(p, camera_id, fps, start_ns)


class PacedSource:
    """A footage source played like a live camera: each frame is handed out when its offset
    from the first frame has passed on ``clock`` and is stamped on that clock."""

    def __init__(self, source: VideoSource | FolderSource,
                 clock: Callable[[], int] = time.monotonic_ns,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.source = source
        self.clock = clock
        self.sleep = sleep
        self._pending: list[Frame] = []
        self._offset_ns: int | None = None

    @property
    def finished(self) -> bool:
        return not self._pending and self.source.finished

    def read(self, timeout_s: float = 0.0) -> list[Frame]:
        if not self._pending:
            self._pending = list(self.source.read())
            if not self._pending:
                return []
        frame = self._pending[0]
        if self._offset_ns is None:
            self._offset_ns = self.clock() - frame.t_capture_ns
        due = frame.t_capture_ns + self._offset_ns
        wait_s = (due - self.clock()) / NS_PER_S
        if wait_s > timeout_s:
            self.sleep(max(timeout_s, 0.0))
            return []
        if wait_s > 0:
            self.sleep(wait_s)
        self._pending.pop(0)
        return [Frame(frame.camera_id, frame.frame_number, due, frame.image, frame.name)]

    def close(self) -> None:
        self.source.close()
