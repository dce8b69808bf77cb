"""The perspective condition of 6-DoF: a Hough line map of the real RGB image.

Canny edges, then the probabilistic Hough transform, drawn as thin white lines on black at the
generation size: the input the MLSD line ControlNet was trained on.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from paca.framing import Framing


@dataclass
class LineMap:
    image: np.ndarray  # (H, W, 3) uint8, white lines on black
    segments: np.ndarray  # (N, 4) int: x1, y1, x2, y2 at the generation size

    @property
    def count(self) -> int:
        return len(self.segments)

    def to_frame(self, framing: Framing) -> LineMap:
        """The map on the frame's pixels (the segments stay at the working size they were found at)."""
        return replace(self, image=framing.to_frame(self.image, nearest=True))


def hough_line_map(rgb: np.ndarray, height: int, width: int, canny: tuple[int, int] = (50, 150),
                   min_length: float = 0.05, max_gap: float = 0.01) -> LineMap:
    """Lines shorter than `min_length` (fraction of the shorter side) are dropped as texture."""
    rgb = cv2.resize(np.asarray(rgb, dtype=np.uint8), (width, height), interpolation=cv2.INTER_AREA)
    gray = cv2.GaussianBlur(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), (3, 3), 0)
    edges = cv2.Canny(gray, *canny)
    side = min(height, width)
    found = cv2.HoughLinesP(edges, rho=1, theta=np.pi / 180, threshold=max(10, side // 16),
                            minLineLength=max(4, int(min_length * side)), maxLineGap=max(1, int(max_gap * side)))
    segments = np.zeros((0, 4), dtype=np.int32) if found is None else found.reshape(-1, 4).astype(np.int32)
    return draw_lines(segments, height, width)


def draw_lines(segments: np.ndarray, height: int, width: int) -> LineMap:
    """Segments (x1, y1, x2, y2) as thin white lines on black."""
    out = np.zeros((height, width, 3), dtype=np.uint8)
    for x1, y1, x2, y2 in segments:
        cv2.line(out, (int(x1), int(y1)), (int(x2), int(y2)), (255, 255, 255), 1, cv2.LINE_8)
    return LineMap(image=out, segments=segments)


def framed_line_map(work_rgb: np.ndarray, framing: Framing) -> LineMap:
    """The line map of the frame as the model sees it, at the working size.

    A padded frame's bars meet the picture in straight edges that are no line of the scene: lines
    that run along a bar's edge are dropped, so the condition shows only the camera's own lines.
    """
    side = framing.work
    lines = hough_line_map(work_rgb, side, side)
    if framing.fit != "pad" or framing.height == framing.width:
        return lines
    x0, y0, x1, y1 = framing.work_seen()
    seg = lines.segments
    xs, ys = seg[:, [0, 2]], seg[:, [1, 3]]

    def along(values: np.ndarray, edge: int) -> np.ndarray:
        return (np.abs(values - edge) <= 2).all(axis=1)

    bar = along(ys, y0) | along(ys, y1 - 1) | along(xs, x0) | along(xs, x1 - 1)
    return draw_lines(seg[~bar], side, side)
