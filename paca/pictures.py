"""Pictures of what the method saw, for people: a representation's masks over the image it came from."""

from __future__ import annotations

import cv2
import numpy as np


def outline(image: np.ndarray, region: np.ndarray, core: np.ndarray | None) -> np.ndarray:
    """Region outlined in white, core in green, on a copy of `image`."""
    out = np.ascontiguousarray(image.copy())
    for mask, colour in ((region, (255, 255, 255)), (core, (0, 255, 0))):
        if mask is None:
            continue
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, contours, -1, colour, 1)
    return out


def overlay_masks(rgb: np.ndarray, region: np.ndarray, core: np.ndarray | None) -> np.ndarray:
    """What a client sees of a representation (masks only): region tinted red over the image."""
    tint = rgb.astype(np.float32)
    tint[region] = 0.5 * tint[region] + 0.5 * np.array([255, 0, 0])
    return outline(tint.astype(np.uint8), region, core)
