"""Pictures of the BEV for people: the paper's Fig. 3 colours, the planned trajectory, MP4 or GIF files.

Colours (RGB): road dark grey, route light grey, lane boundaries magenta (dashed dimmer), vehicles blue
and pedestrians cyan with older time slices fading into the background, stop lines green / yellow / red by
state, the ego white, the planned trajectory green. Only for viewing: the policy never sees these images.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from types import TracebackType

import cv2
import numpy as np

from common.sim.bev import CHANNELS, BevConfig
from common.vehicle import VehicleGeometry

ROAD = (60, 60, 60)
ROUTE = (170, 170, 170)
SOLID_LINE = (255, 0, 255)
DASHED_LINE = (150, 0, 150)
VEHICLE = (40, 90, 255)
PEDESTRIAN = (0, 255, 255)
EGO = (255, 255, 255)
TRAJECTORY = (0, 230, 0)
SIGNAL_COLOURS = {80: (0, 200, 0), 170: (255, 210, 0), 255: (255, 0, 0)}
"""Channel 12-15 value -> colour: green light, yellow light, red light or owed stop sign."""
HISTORY_WEIGHTS = (0.25, 0.45, 0.7, 1.0)
"""Colour strength of the time slices -1.5, -1.0, -0.5, 0 s: the past fades into the background."""


def _paint(image: np.ndarray, mask: np.ndarray, colour: tuple[int, int, int], weight: float = 1.0) -> None:
    if weight >= 1.0:
        image[mask] = colour
    else:
        image[mask] = (image[mask] * (1 - weight) + np.asarray(colour) * weight).astype(np.uint8)


def render_rgb(bev: np.ndarray, config: BevConfig = BevConfig(), geometry: VehicleGeometry = VehicleGeometry(),
               trajectory_pixels: np.ndarray | None = None, scale: int = 2,
               captions: Sequence[str] = ()) -> np.ndarray:
    """(H*scale, W*scale, 3) uint8 RGB picture of a (15, H, W) BEV observation.

    ``trajectory_pixels`` are (N, 2) image (column, row) points of the planned trajectory at BEV
    resolution (``common.sim.bev.world_to_pixels``); ``captions`` are lines of text written in a band
    above the picture (``caption_band``), so they hide nothing of the BEV (stop lines appear at its top).
    """
    if bev.ndim != 3 or bev.shape[0] != CHANNELS:
        raise ValueError(f"expected a ({CHANNELS}, H, W) BEV, got shape {bev.shape}")
    if scale < 1:
        raise ValueError(f"scale must be a positive integer, got {scale}")
    height, width = bev.shape[1:]
    image = np.zeros((height, width, 3), np.uint8)
    _paint(image, bev[0] > 0, ROAD)
    _paint(image, bev[1] > 0, ROUTE)
    _paint(image, bev[2] == config.dashed_line_value, DASHED_LINE)
    _paint(image, bev[2] == config.solid_line_value, SOLID_LINE)
    for value, colour in SIGNAL_COLOURS.items():
        _paint(image, bev[14] == value, colour)
    for first, colour in ((3, VEHICLE), (7, PEDESTRIAN)):
        for slot, weight in enumerate(HISTORY_WEIGHTS):
            _paint(image, bev[first + slot] > 0, colour, weight)

    if scale > 1:
        image = cv2.resize(image, (width * scale, height * scale), interpolation=cv2.INTER_NEAREST)
    ppm = config.pixels_per_metre * scale
    col, row = (c * scale for c in config.ego_pixel)
    half_length, half_width = geometry.length / 2 * ppm, geometry.width / 2 * ppm
    cv2.rectangle(image, (round(col - half_width), round(row - half_length)),
                  (round(col + half_width), round(row + half_length)), EGO, cv2.FILLED)
    if trajectory_pixels is not None and len(trajectory_pixels) >= 2:
        points = np.round(np.asarray(trajectory_pixels) * scale * 8).astype(np.int32)
        cv2.polylines(image, [points], False, TRAJECTORY, max(1, scale), cv2.LINE_AA, 3)
        for point in points:
            cv2.circle(image, (int(point[0]), int(point[1])), 2 * scale * 8, TRAJECTORY, cv2.FILLED, cv2.LINE_AA, 3)
    if captions:
        image = np.concatenate([caption_band(width * scale, captions), image], axis=0)
    return image


def caption_band(width: int, captions: Sequence[str]) -> np.ndarray:
    """(h, width, 3) black band with ``captions`` in white, one line each; text grows with the width
    (16 px lines on a 384 px picture) and h is even, as video encoders want."""
    font = max(0.35, width / 850)
    line = 2 * round(18 * font)
    band = np.zeros((line * len(captions) + line // 2, width, 3), np.uint8)
    for k, text in enumerate(captions):
        cv2.putText(band, text, (round(13 * font), line * (k + 1)), cv2.FONT_HERSHEY_SIMPLEX, font, EGO,
                    max(1, round(2 * font)), cv2.LINE_AA)
    return band


class VideoWriter:
    """Writes RGB frames to ``.mp4`` (OpenCV, mp4v) or ``.gif`` (Pillow), chosen by the file suffix.

        with VideoWriter("episode.mp4", fps=10) as video:
            video.write(frame)
    """

    def __init__(self, path: str | Path, fps: float = 10.0) -> None:
        self.path = Path(path)
        self.fps = fps
        self.frames_written = 0
        self._suffix = self.path.suffix.lower()
        if self._suffix not in (".mp4", ".gif"):
            raise ValueError(f"video path must end in .mp4 or .gif, got {self.path}")
        if fps <= 0:
            raise ValueError(f"fps must be positive, got {fps}")
        self._gif_frames: list[np.ndarray] = []
        self._mp4: cv2.VideoWriter | None = None
        self._size: tuple[int, int] | None = None

    def write(self, frame: np.ndarray) -> None:
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise ValueError(f"frames must be (H, W, 3) uint8 RGB, got {frame.shape} {frame.dtype}")
        size = (frame.shape[1], frame.shape[0])
        if self._size is None:
            self._size = size
            self.path.parent.mkdir(parents=True, exist_ok=True)
            if self._suffix == ".mp4":
                self._mp4 = cv2.VideoWriter(str(self.path), cv2.VideoWriter.fourcc(*"mp4v"), self.fps, size)
                if not self._mp4.isOpened():
                    raise OSError(f"OpenCV cannot open {self.path} for MP4 writing")
        elif size != self._size:
            raise ValueError(f"frame size {size} differs from the first frame's {self._size}")
        if self._mp4 is not None:
            self._mp4.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
        else:
            self._gif_frames.append(frame.copy())
        self.frames_written += 1

    def close(self) -> None:
        if self._mp4 is not None:
            self._mp4.release()
            self._mp4 = None
        if self._gif_frames:
            from PIL import Image  # only GIFs need Pillow

            images = [Image.fromarray(frame) for frame in self._gif_frames]
            images[0].save(self.path, save_all=True, append_images=images[1:], loop=0,
                           duration=round(1000 / self.fps))
            self._gif_frames = []

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()
