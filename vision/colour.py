"""Colour classes as per-channel lookup tables, a per-frame lighting normaliser, and learning.

A colour profile (TOML, ``vision/colours/default.toml``) gives each class one or more boxes
``min_bgr``..``max_bgr`` in *normalised* BGR: the frame's own lighting is divided out first, so
that the field's green channel reads ``normalise.field_level`` everywhere in the image and white
is neutral. The normaliser measures that lighting on a sparse sample of the frame, per tile of a
``normalise.tiles`` grid (uneven light, vignetting), as the median green of the field-coloured
pixels, plus one white balance from the bright neutral pixels (the lines), when there are enough.

The lighting is never applied to the pixels. It is folded into the tables instead: for each tile
and channel, ``table[v]`` holds the bits of the boxes whose range contains ``v * gain``, so the
per-pixel work is three table lookups and two ANDs (a box is the AND of its three channel
ranges), whatever the lighting: one compiled pass, ``vision.kernels.lookup_bits``. Bit k of the
result is box k; a class is the OR of its boxes' bits. Up to 8 boxes give a uint8 image, up to
16 a uint16 one.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import cv2
import msgspec
import numpy as np
from msgspec import Meta

from core.config import read_toml
from core.errors import UserError
from vision.jit import kernels

#: Every colour class a profile may define (``green`` is the light green of the id dots).
CLASSES = ("field", "white", "orange", "blue", "yellow", "pink", "green", "black")
#: The classes the detector finds blobs of.
BLOB_CLASSES = ("orange", "blue", "yellow", "pink", "green")
#: Which blob classes are traced in one mask (``vision.blobs.find_bits_blobs``): all but orange,
#: whose boxes overlap yellow's by design (a dim yellow is orange by hue), so a yellow dot's
#: outline would mix the two on every frame.
SHARED = tuple(c != "orange" for c in BLOB_CLASSES)
PROFILES_DIR = Path(__file__).resolve().parent / "colours"
DEFAULT_PROFILE = PROFILES_DIR / "default.toml"

Level = Annotated[int, Meta(ge=0, le=255)]


class ColourProfileError(UserError):
    """A colour profile or sample file problem, naming the file and the key."""


class ColourBox(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One box of a class in normalised BGR, bounds included."""

    min_bgr: tuple[Level, Level, Level]
    max_bgr: tuple[Level, Level, Level]

    def __post_init__(self) -> None:
        if any(lo > hi for lo, hi in zip(self.min_bgr, self.max_bgr, strict=True)):
            raise ValueError(f"min_bgr {self.min_bgr} exceeds max_bgr {self.max_bgr}")


class NormaliseSettings(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How the frame's lighting is measured (see the module docstring)."""

    field_level: Annotated[float, Meta(gt=0, le=255)] = 90.0
    tiles: tuple[Annotated[int, Meta(ge=1, le=16)], Annotated[int, Meta(ge=1, le=16)]] = (4, 3)
    white_balance: bool = True
    sample_px: Annotated[int, Meta(ge=1000)] = 20000
    min_gain: Annotated[float, Meta(gt=0)] = 0.25
    max_gain: Annotated[float, Meta(gt=0)] = 4.0


class ColourProfile(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Colour classes as boxes in normalised BGR, and the normaliser's settings."""

    normalise: NormaliseSettings = msgspec.field(default_factory=NormaliseSettings)
    classes: dict[str, tuple[ColourBox, ...]]

    def __post_init__(self) -> None:
        unknown = [name for name in self.classes if name not in CLASSES]
        if unknown:
            raise ValueError(f"unknown colour class {unknown[0]!r} (known: {', '.join(CLASSES)})")
        empty = [name for name, boxes in self.classes.items() if not boxes]
        if empty:
            raise ValueError(f"colour class {empty[0]!r} has no box")

    def to_toml(self) -> dict:
        """The profile as a TOML-ready document (``tomli_w.dumps``)."""
        return msgspec.to_builtins(self)


def _profile_error(source: str, exc: Exception, prefix: str = "") -> ColourProfileError:
    msg = str(exc)
    reason, _, where = msg.partition(" - at `")
    key = where.rstrip("`").removeprefix("$")
    for lead in ("Object contains unknown field `", "Object missing required field `"):
        if reason.startswith(lead):
            name = reason.split("`", 2)[1]
            key = f"{key}.{name}"
            reason = "unknown key" if "unknown" in lead else "missing required key"
    key = (prefix + key).lstrip(".") or "(top level)"
    return ColourProfileError(f"{source}: key '{key}': {reason}")


def parse_profile(data: Mapping, source: str) -> ColourProfile:
    """Validate a parsed profile document; errors name ``source`` and the key."""
    raw = dict(data)
    unknown = [k for k in raw if k not in ("normalise", "classes")]
    if unknown:
        raise ColourProfileError(f"{source}: key '{unknown[0]}': unknown key")
    classes = raw.get("classes")
    if not isinstance(classes, Mapping):
        raise ColourProfileError(f"{source}: key 'classes': missing required table")
    boxes: dict[str, tuple[ColourBox, ...]] = {}
    for name, entry in classes.items():
        if name not in CLASSES:
            raise ColourProfileError(f"{source}: key 'classes.{name}': unknown colour class "
                                     f"'{name}' (known: {', '.join(CLASSES)})")
        try:
            boxes[name] = msgspec.convert(entry, tuple[ColourBox, ...], strict=False)
        except msgspec.ValidationError as exc:
            raise _profile_error(source, exc, f"classes.{name}") from None
        if not boxes[name]:
            raise ColourProfileError(f"{source}: key 'classes.{name}': no box")
    try:
        normalise = msgspec.convert(raw.get("normalise", {}), NormaliseSettings, strict=False)
    except msgspec.ValidationError as exc:
        raise _profile_error(source, exc, "normalise") from None
    return ColourProfile(normalise=normalise, classes=boxes)


def load_profile(path: str | Path | None = None) -> ColourProfile:
    """A colour profile by file path or by name in ``vision/colours`` (default: ``default``)."""
    if path is None:
        path = DEFAULT_PROFILE
    path = Path(path)
    if not path.is_file() and (PROFILES_DIR / f"{path}.toml").is_file():
        path = PROFILES_DIR / f"{path}.toml"
    if not path.exists():
        raise ColourProfileError(f"{path}: no such colour profile")
    return parse_profile(read_toml(path, ColourProfileError), str(path))


# --- lighting -------------------------------------------------------------------------------


def tile_edges(size: int, n: int) -> np.ndarray:
    """Pixel edges (n + 1,) of ``n`` near-equal tiles over ``size`` pixels."""
    return np.round(np.linspace(0, size, n + 1)).astype(int)


def field_pixels(sample: np.ndarray) -> np.ndarray:
    """True where a pixel (BGR, int) looks like field carpet: green clearly dominant, unclipped."""
    b, g, r = sample[..., 0], sample[..., 1], sample[..., 2]
    return (g * 5 > r * 6) & (g * 5 > b * 6) & (g >= 12) & (g <= 245)


def measure_lighting(image_bgr: np.ndarray, settings: NormaliseSettings) -> np.ndarray:
    """Per-tile, per-channel gains (ty, tx, 3) that map this frame to the profile's lighting.

    Gain = ``field_level`` / the tile's median field green (tiles with too little field take the
    frame's median), times one white balance from bright, neutral, unclipped pixels.
    """
    h, w = image_bgr.shape[:2]
    step = max(1, round(math.sqrt(h * w / settings.sample_px)))
    sample = image_bgr[step // 2::step, step // 2::step].astype(np.int32)
    nx, ny = settings.tiles
    fmask = field_pixels(sample)
    green = sample[..., 1]
    overall = float(np.median(green[fmask])) if fmask.sum() >= 16 else float(np.median(green))
    overall = max(overall, 1.0)
    ys = tile_edges(sample.shape[0], ny)
    xs = tile_edges(sample.shape[1], nx)
    level = np.full((ny, nx), overall)
    for iy in range(ny):
        for ix in range(nx):
            m = fmask[ys[iy]:ys[iy + 1], xs[ix]:xs[ix + 1]]
            if m.sum() >= max(8, m.size // 8):
                level[iy, ix] = max(float(np.median(green[ys[iy]:ys[iy + 1],
                                                          xs[ix]:xs[ix + 1]][m])), 1.0)
    scalar = np.clip(settings.field_level / level, settings.min_gain, settings.max_gain)
    balance = np.ones(3)
    if settings.white_balance:
        iy = np.minimum(np.searchsorted(ys, np.arange(sample.shape[0]), "right") - 1, ny - 1)
        ix = np.minimum(np.searchsorted(xs, np.arange(sample.shape[1]), "right") - 1, nx - 1)
        lit = sample * scalar[iy][:, ix][..., None]
        lo, hi = lit.min(axis=2), lit.max(axis=2)
        white = (lo >= 2.2 * settings.field_level) & (lo >= 0.8 * hi) & (sample.max(axis=2) < 250)
        if white.sum() >= 20:
            mean = lit[white].mean(axis=0)
            balance = np.clip(mean.mean() / mean, 0.75, 1.33)
    return (scalar[..., None] * balance[None, None, :]).astype(np.float32)


# --- tables ---------------------------------------------------------------------------------


class Scratch:
    """Buffers reused from frame to frame, by name: a real-time loop allocates once (fresh
    frame-sized arrays cost page faults on every frame). An array got for a name is valid until
    that name is asked for again."""

    def __init__(self) -> None:
        self._views: dict[str, np.ndarray] = {}
        self._flat: dict[str, np.ndarray] = {}

    def get(self, name: str, shape: tuple[int, ...], dtype) -> np.ndarray:
        """A C-contiguous array (contents undefined) of ``shape`` and ``dtype``."""
        view = self._views.get(name)
        if view is not None and view.shape == shape and view.dtype == dtype:
            return view
        size = math.prod(shape) * np.dtype(dtype).itemsize
        flat = self._flat.get(name)
        if flat is None or flat.size < size:
            flat = self._flat[name] = np.empty(max(size, 1), np.uint8)
        view = self._views[name] = flat[:size].view(dtype).reshape(shape)
        return view


@dataclass(frozen=True)
class ColourTable:
    """Compiled lookup tables of some classes of a profile, under one lighting measurement.

    ``tables[c]`` is channel c's 256-entry table; ``class_bits[name]`` the bits of that class's
    boxes in the classified image. Lighting measured on one tile is folded into the tables; on a
    grid of tiles it varies over the frame, so the tables are for gain 1 and ``gain_map`` (the
    tile gains interpolated to every pixel, fixed point x ``GAIN_ONE``) scales the frame first:
    one ``cv2.multiply``, then the tables on whole channels. (Per-tile tables on tile views were
    measured slower at 780 x 580: 144 ``cv2.LUT`` calls cost more than the multiply.)
    """

    class_bits: dict[str, int]
    tables: np.ndarray
    gain_map: np.ndarray | None
    x_edges: np.ndarray
    y_edges: np.ndarray
    dtype: type

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.y_edges[-1]), int(self.x_edges[-1])

    @functools.cached_property
    def tile_index(self) -> tuple[np.ndarray, np.ndarray]:
        """The lighting tile row of every image row and tile column of every image column."""
        return tuple(np.repeat(np.arange(len(e) - 1), np.diff(e))
                     for e in (self.y_edges, self.x_edges))

    def classify(self, image_bgr: np.ndarray, scratch: Scratch | None = None) -> np.ndarray:
        """Box bits of every pixel of a full frame (uint8 or uint16, H x W), computed in
        ``scratch``'s buffers when given."""
        scratch = scratch or Scratch()
        if self.gain_map is not None:
            image_bgr = cv2.multiply(image_bgr, self.gain_map, scale=1.0 / GAIN_ONE,
                                     dst=scratch.get("lit", image_bgr.shape, np.uint8))
        return self._lookup(image_bgr, scratch)

    def classify_windows(self, image_bgr: np.ndarray, windows: np.ndarray, rows: np.ndarray,
                         scratch: Scratch) -> np.ndarray:
        """Box bits of a mosaic of image windows: window k (x0, y0, x1, y1, ends excluded) of
        ``windows`` (n, 4) is copied to column 0, row ``rows[k]`` of the mosaic and lit like
        the full frame (its part of the gain map copied alike, one multiply for the mosaic);
        the rest of the mosaic is 0 (rows between windows keep their blobs apart). The copies
        are one compiled call per image (``vision.kernels.gather_windows``), not a slice
        assignment per window."""
        x0, y0, x1, y1 = windows.T
        shape = (int((rows + y1 - y0).max()) + 1, int((x1 - x0).max()), 3)
        mosaic = scratch.get("mosaic", shape, np.uint8)
        gather = kernels().gather_windows
        width = image_bgr.shape[1]
        gather(np.ascontiguousarray(image_bgr).reshape(-1), width, 3, windows, rows,
               mosaic.reshape(-1), shape[1])
        if self.gain_map is not None:
            gain_mosaic = scratch.get("mosaic_gain", shape, np.uint8)
            gather(self.gain_map.reshape(-1), width, 3, windows, rows, gain_mosaic.reshape(-1),
                   shape[1])
            mosaic = cv2.multiply(mosaic, gain_mosaic, scale=1.0 / GAIN_ONE, dst=mosaic)
        return self._lookup(mosaic, scratch)

    def _lookup(self, image_bgr: np.ndarray, scratch: Scratch) -> np.ndarray:
        bits = scratch.get("bits", image_bgr.shape[:2], self.dtype)
        kernels().lookup_bits(np.ascontiguousarray(image_bgr).reshape(-1), self.tables,
                              bits.reshape(-1))
        return bits

    def mask(self, bits: np.ndarray, name: str, out: np.ndarray | None = None) -> np.ndarray:
        """uint8 mask (non-zero = in class ``name``) of a classified image (into ``out``)."""
        if bits.dtype == np.uint8:
            return cv2.bitwise_and(bits, self.class_bits[name], dst=out)
        return cv2.compare(cv2.bitwise_and(bits, self.class_bits[name]), 0, cv2.CMP_NE, dst=out)

    @functools.cached_property
    def shared_class_of(self) -> np.ndarray:
        """For every bits value, the blob class (index into ``BLOB_CLASSES``) it belongs to among
        those traced together (``SHARED``); -1 for values in several of them."""
        values = np.arange(1 << (8 * np.dtype(self.dtype).itemsize))
        hits = [(values & self.class_bits[c]) != 0 for c, sh in zip(BLOB_CLASSES, SHARED,
                                                                    strict=True) if sh]
        index = [k for k, sh in enumerate(SHARED) if sh]
        out = np.full(len(values), -1, np.int64)
        for k, hit in zip(index, hits, strict=True):
            out[hit] = k
        out[np.sum(hits, axis=0) > 1] = -1
        return out

    @functools.cached_property
    def trace_groups(self) -> tuple[int, np.ndarray, np.ndarray]:
        """How ``vision.blobs.find_bits_blobs`` traces the blob classes: the bits of those
        traced in one mask (``SHARED``), and the bits and ``BLOB_CLASSES`` indices of those
        traced alone."""
        shared = 0
        for c, sh in zip(BLOB_CLASSES, SHARED, strict=True):
            shared |= self.class_bits[c] if sh else 0
        alone = [k for k, sh in enumerate(SHARED) if not sh]
        return (shared, np.array([self.class_bits[BLOB_CLASSES[k]] for k in alone], np.int64),
                np.array(alone, np.int64))

    def blob_bits(self) -> list[int]:
        """The bits of each of ``BLOB_CLASSES``."""
        return [self.class_bits[c] for c in BLOB_CLASSES]


def box_tables(profile: ColourProfile, gain_bgr, classes: Sequence[str] = BLOB_CLASSES):
    """Per-channel tables (3, 256) of ``classes``' boxes under one gain per channel, the bits
    of each class, and the table dtype."""
    boxes: list[tuple[str, ColourBox]] = []
    for name in classes:
        if name not in profile.classes:
            raise ColourProfileError(f"colour profile has no class {name!r}")
        boxes += [(name, box) for box in profile.classes[name]]
    if len(boxes) > 16:
        raise ColourProfileError(f"colour profile: {len(boxes)} boxes in classes "
                                 f"{', '.join(classes)}; at most 16 fit one table")
    dtype = np.uint8 if len(boxes) <= 8 else np.uint16
    lo = np.array([b.min_bgr for _, b in boxes], np.float32)  # (K, 3)
    hi = np.array([b.max_bgr for _, b in boxes], np.float32)
    lit = np.minimum(np.asarray(gain_bgr, np.float32).reshape(3, 1)
                     * np.arange(256, dtype=np.float32), 255.0)  # (3, 256)
    inside = (lit[..., None] >= lo.T[:, None, :]) & (lit[..., None] <= hi.T[:, None, :])
    weights = (1 << np.arange(len(boxes))).astype(np.int64)
    tables = (inside.astype(np.int64) * weights).sum(axis=-1).astype(dtype)
    class_bits: dict[str, int] = {}
    for k, (name, _) in enumerate(boxes):
        class_bits[name] = class_bits.get(name, 0) | (1 << k)
    return np.ascontiguousarray(tables), class_bits, dtype


#: fixed-point one of ``ColourTable.gain_map`` (gains up to 255 / 64, about 4)
GAIN_ONE = 64


def compile_table(profile: ColourProfile, gains: np.ndarray, size_hw: tuple[int, int],
                  classes: Sequence[str] = BLOB_CLASSES) -> ColourTable:
    """Lookup tables for ``classes`` of ``profile`` under per-tile ``gains`` (ty, tx, 3)."""
    ny, nx = gains.shape[:2]
    h, w = size_hw
    if ny == nx == 1:
        tables, bits, dtype = box_tables(profile, gains[0, 0], classes)
        gain_map = None
    else:
        tables, bits, dtype = box_tables(profile, np.ones(3), classes)
        # tile gains hold at tile centres; bilinear in between, constant beyond the outer ones
        smooth = cv2.resize(gains.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
        # rounded and saturated to uint8 in one pass (np.round, clip, astype: 4x slower)
        gain_map = cv2.convertScaleAbs(smooth, alpha=GAIN_ONE)
    return ColourTable(class_bits=bits, tables=tables, gain_map=gain_map,
                       x_edges=tile_edges(w, nx), y_edges=tile_edges(h, ny), dtype=dtype)


def normalised(image_bgr: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """The frame with its lighting divided out (float32), for learning and inspection only."""
    h, w = image_bgr.shape[:2]
    ny, nx = gains.shape[:2]
    iy = np.minimum(np.searchsorted(tile_edges(h, ny), np.arange(h), "right") - 1, ny - 1)
    ix = np.minimum(np.searchsorted(tile_edges(w, nx), np.arange(w), "right") - 1, nx - 1)
    return np.minimum(image_bgr.astype(np.float32) * gains[iy][:, ix], 255.0)


# --- learning from labelled samples -----------------------------------------------------------


def read_label_mask(path: str | Path, size_hw: tuple[int, int]) -> dict[str, np.ndarray]:
    """Labelled pixels of a mask PNG: grey level k + 1 marks class ``CLASSES[k]``, 0 unlabelled.

    Returns ``{class: (N, 2) pixel (u, v)}``.
    """
    mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if mask is None:
        raise ColourProfileError(f"{path}: not a readable image")
    if mask.ndim == 3:
        mask = mask[..., 0]
    if mask.shape != tuple(size_hw):
        raise ColourProfileError(f"{path}: mask is {mask.shape[1]}x{mask.shape[0]}, the frame "
                                 f"{size_hw[1]}x{size_hw[0]}")
    if mask.max() > len(CLASSES):
        raise ColourProfileError(f"{path}: label {int(mask.max())} is not a class "
                                 f"(1..{len(CLASSES)} = {', '.join(CLASSES)})")
    out = {}
    for k, name in enumerate(CLASSES):
        v, u = np.nonzero(mask == k + 1)
        if len(u):
            out[name] = np.stack([u, v], axis=1)
    return out


def read_clicked_pixels(path: str | Path) -> dict[str, np.ndarray]:
    """Clicked pixels from a text file of lines ``u, v, class`` (``#`` comments, blank lines)."""
    path = Path(path)
    try:
        text = path.read_text()
    except (FileNotFoundError, IsADirectoryError):
        raise ColourProfileError(f"{path}: no such sample file") from None
    except OSError as exc:
        raise ColourProfileError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ColourProfileError(f"{path}: not a sample file (not UTF-8 text)") from None
    out: dict[str, list] = {}
    for n, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = [p.strip() for p in line.replace(",", " ").split()]
        if len(parts) != 3 or parts[2] not in CLASSES:
            raise ColourProfileError(f"{path}: line {n}: expected 'u, v, class' with class one "
                                     f"of {', '.join(CLASSES)}, got {line!r}")
        try:
            out.setdefault(parts[2], []).append((float(parts[0]), float(parts[1])))
        except ValueError:
            raise ColourProfileError(f"{path}: line {n}: u and v must be numbers") from None
    return {k: np.array(v) for k, v in out.items()}


def learn_profile(samples: Iterable[tuple[np.ndarray, Mapping[str, np.ndarray]]],
                  base: ColourProfile | None = None, margin: int = 12,
                  radius_px: int = 0) -> ColourProfile:
    """A profile whose boxes cover the labelled samples of each class, lighting divided out.

    ``samples`` yields (frame, {class: (N, 2) pixels}); each pixel (and its neighbours within
    ``radius_px``) contributes its normalised colour. A learned class gets one box from the 1st
    to the 99th percentile per channel, widened by ``margin``; classes without samples keep
    ``base``'s boxes.
    """
    base = base or load_profile()
    values: dict[str, list[np.ndarray]] = {}
    for image, labelled in samples:
        norm = normalised(image, measure_lighting(image, base.normalise))
        h, w = image.shape[:2]
        for name, pix in labelled.items():
            if name not in CLASSES:
                raise ColourProfileError(f"samples: unknown colour class {name!r}")
            pix = np.round(np.asarray(pix, float)).astype(int).reshape(-1, 2)
            offs = np.arange(-radius_px, radius_px + 1)
            du, dv = (a.ravel() for a in np.meshgrid(offs, offs))
            u = (pix[:, 0:1] + du[None]).ravel()
            v = (pix[:, 1:2] + dv[None]).ravel()
            ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
            if not ok.all() and radius_px == 0:
                raise ColourProfileError(f"samples: pixel of class {name!r} outside the "
                                         f"{w}x{h} frame")
            values.setdefault(name, []).append(norm[v[ok], u[ok]])
    classes = dict(base.classes)
    for name, chunks in values.items():
        px = np.concatenate(chunks)
        lo = np.clip(np.floor(np.percentile(px, 1, axis=0)) - margin, 0, 255).astype(int)
        hi = np.clip(np.ceil(np.percentile(px, 99, axis=0)) + margin, 0, 255).astype(int)
        classes[name] = (ColourBox(min_bgr=tuple(int(x) for x in lo),
                                   max_bgr=tuple(int(x) for x in hi)),)
    return ColourProfile(normalise=base.normalise, classes=classes)
