"""A camera frame of any size seen at the model's working size, and the way back.

Diffusion models work at the square size they were trained at (512 px for SD 1.5, 64 px for
`toy`); cameras do not (848x480, 1280x720). The model sees the frame fitted into a square: its
centre square (`crop`, as SD's training images were cut) or the whole frame with bars (`pad`).
Everything the model returns (maps, masks, goal depth, images) is mapped back onto the frame's own
pixels, so the frame's depth and intrinsics stay valid for matching and poses: nothing downstream
ever sees the working size.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from paca.errors import InputError
from paca.limits import MAX_FRAME_SIDE, MIN_FRAME_SIDE

FITS = ("crop", "pad")
FIT = "crop"


def check_fit(fit: str, field: str = "fit") -> None:
    if fit not in FITS:
        raise InputError(field, f"must be one of {FITS}, got {fit!r}")


def check_frame_side(value: int, field: str) -> None:
    if not MIN_FRAME_SIDE <= value <= MAX_FRAME_SIDE:
        raise InputError(field, f"must be between {MIN_FRAME_SIDE} and {MAX_FRAME_SIDE} pixels, got {value}")


@dataclass(frozen=True)
class Framing:
    """The square `[x0, x0 + side) x [y0, y0 + side)` of frame pixels that the model sees at `work` px.

    With `pad` the square reaches past the frame (x0 or y0 < 0) and the model sees bars there; with
    `crop` it lies inside and the frame outside it is not seen.
    """

    height: int
    width: int
    work: int
    fit: str
    x0: int
    y0: int
    side: int

    @classmethod
    def of(cls, height: int, width: int, work: int, fit: str = FIT, field: str | None = "frame") -> Framing:
        """`field` names the frame in errors (`image` gives `image.height`; None plain `height`)."""
        check_fit(fit)
        prefix = f"{field}." if field else ""
        check_frame_side(height, f"{prefix}height")
        check_frame_side(width, f"{prefix}width")
        side = min(height, width) if fit == "crop" else max(height, width)
        return cls(height, width, int(work), fit, (width - side) // 2, (height - side) // 2, side)

    @property
    def scale(self) -> float:
        """Working pixels per frame pixel: the detail of whatever the model returns, on the frame."""
        return self.work / self.side

    @property
    def identity(self) -> bool:
        return self.height == self.width == self.work

    @property
    def seen(self) -> tuple[int, int, int, int]:
        """The frame pixels the model sees, (x0, y0, x1, y1) with x1, y1 exclusive."""
        return (max(self.x0, 0), max(self.y0, 0), min(self.x0 + self.side, self.width),
                min(self.y0 + self.side, self.height))

    def seen_mask(self) -> np.ndarray:
        """(H, W) bool: the frame pixels the model sees."""
        x0, y0, x1, y1 = self.seen
        mask = np.zeros((self.height, self.width), dtype=bool)
        mask[y0:y1, x0:x1] = True
        return mask

    def work_seen(self) -> tuple[int, int, int, int]:
        """The working pixels that show the frame (not a bar), (x0, y0, x1, y1) with x1, y1 exclusive."""
        x0, y0, x1, y1 = self.seen
        s = self.work / self.side
        return (round((x0 - self.x0) * s), round((y0 - self.y0) * s), round((x1 - self.x0) * s),
                round((y1 - self.y0) * s))

    def _overlap(self) -> tuple[slice, slice, slice, slice]:
        """(frame rows, frame cols, square rows, square cols) of the part both share."""
        fx0, fy0, fx1, fy1 = self.seen
        return (slice(fy0, fy1), slice(fx0, fx1), slice(fy0 - self.y0, fy1 - self.y0),
                slice(fx0 - self.x0, fx1 - self.x0))

    def to_work(self, image: np.ndarray, fill: float = 0) -> np.ndarray:
        """The frame (H, W[, C]) as the model sees it, (work, work[, C]); bars are `fill`."""
        if image.shape[:2] != (self.height, self.width):
            raise ValueError(f"image is {image.shape[:2]}, the framing is for {(self.height, self.width)}")
        if self.identity:
            return image
        fr, fc, sr, sc = self._overlap()
        square = np.full((self.side, self.side, *image.shape[2:]), fill, dtype=image.dtype)
        square[sr, sc] = image[fr, fc]
        interp = cv2.INTER_AREA if self.side > self.work else cv2.INTER_LINEAR
        return _resize(square, self.work, self.work, interp)

    def to_frame(self, image: np.ndarray, fill: float = 0, nearest: bool = False) -> np.ndarray:
        """What the model produced at (work, work[, C]) on the frame's pixels; unseen pixels are `fill`.

        Maps and images are interpolated bilinearly; `nearest` keeps labels and masks exact.
        """
        if image.shape[:2] != (self.work, self.work):
            raise ValueError(f"image is {image.shape[:2]}, the working size is {self.work}")
        if self.identity:
            return image
        interp = cv2.INTER_NEAREST if nearest else (cv2.INTER_AREA if self.work > self.side else cv2.INTER_LINEAR)
        square = _resize(image, self.side, self.side, interp)
        fr, fc, sr, sc = self._overlap()
        out = np.full((self.height, self.width, *image.shape[2:]), fill, dtype=image.dtype)
        out[fr, fc] = square[sr, sc]
        return out

    def to_dict(self) -> dict:
        x0, y0, x1, y1 = self.seen
        return {"frame": [self.width, self.height], "work": [self.work, self.work], "fit": self.fit,
                "seen": [x0, y0, x1, y1], "scale": self.scale}


def _resize(image: np.ndarray, height: int, width: int, interp: int) -> np.ndarray:
    if image.dtype == np.bool_:
        return cv2.resize(image.astype(np.uint8), (width, height), interpolation=cv2.INTER_NEAREST).astype(bool)
    out = cv2.resize(image, (width, height), interpolation=interp)
    return out.reshape(height, width, *image.shape[2:])


DISTORTION_MODELS = ("plumb_bob", "rational_polynomial", "equidistant")  # ROS CameraInfo's names


def undistort(rgb: np.ndarray, depth: np.ndarray | None, k: tuple[float, float, float, float], d: list[float],
              model: str) -> tuple[np.ndarray, np.ndarray | None]:
    """Colour and registered depth as a pinhole camera with the same K would see them (OpenCV's maps).

    Masks, depth lifting and poses all assume a pinhole camera: a lens's distortion left in bends
    every ray off the pixel it is read at. Colour is interpolated; depth takes the nearest reading,
    so no depth is invented across an object's edge.
    """
    model = model or "plumb_bob"
    if model not in DISTORTION_MODELS:
        raise InputError("distortion_model", f"must be one of {DISTORTION_MODELS} (or empty), got {model!r}")
    coeffs = np.asarray(d, dtype=np.float64)
    if model == "equidistant" and len(coeffs) != 4:
        raise InputError("D", f"equidistant (fisheye) distortion takes 4 coefficients, got {len(coeffs)}")
    if model != "equidistant" and len(coeffs) not in (4, 5, 8, 12, 14):
        raise InputError("D", f"{model} distortion takes 4, 5, 8, 12 or 14 coefficients, got {len(coeffs)}")
    fx, fy, cx, cy = k
    kmat = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    h, w = rgb.shape[:2]
    if model == "equidistant":
        mx, my = cv2.fisheye.initUndistortRectifyMap(kmat, coeffs, np.eye(3), kmat, (w, h), cv2.CV_32FC1)
    else:
        mx, my = cv2.initUndistortRectifyMap(kmat, coeffs, None, kmat, (w, h), cv2.CV_32FC1)
    out = cv2.remap(rgb, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    if depth is not None:
        depth = cv2.remap(depth, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT)
    return out, depth
