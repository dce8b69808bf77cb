"""Depth noise shaped like an Intel RealSense D405: error growing with depth squared, holes at edges."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class DepthNoise:
    """Stereo depth error model.

    Stereo depth error grows with z^2 (disparity error is roughly constant), so
    sigma = sigma_coeff * z^2, truncated at `clip_sigmas` so tests can bound it. Stereo matching fails
    at depth discontinuities (occlusion shadows, found as jumps in inverse depth) and at random
    textureless spots: those pixels read 0, as the camera reports them.
    """

    sigma_coeff: float = 0.005
    clip_sigmas: float = 3.0
    edge_threshold: float = 0.01
    edge_dropout: float = 0.6
    spot_rate: float = 4e-4
    min_range: float = 0.07
    max_range: float = 1.5

    def apply(self, depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Noisy copy of a clean depth map (metres, 0 = no reading)."""
        z = depth.astype(np.float64)
        valid = z > 0
        sigma = self.sigma_coeff * z**2
        noise = np.clip(rng.standard_normal(z.shape), -self.clip_sigmas, self.clip_sigmas) * sigma
        out = np.where(valid, z + noise, 0.0)

        # A plane has inverse depth affine in (u, v): its Laplacian vanishes except at discontinuities.
        inv = np.where(valid, 1.0 / np.maximum(z, 1e-6), 0.0).astype(np.float32)
        lap = np.abs(cv2.Laplacian(inv, cv2.CV_32F, ksize=1))
        edges = (lap > self.edge_threshold).astype(np.uint8)
        edges = cv2.dilate(edges, np.ones((2, 2), np.uint8)).astype(bool)
        holes = edges & (rng.random(z.shape) < self.edge_dropout)

        spots = (rng.random(z.shape) < self.spot_rate).astype(np.uint8)
        spots = cv2.dilate(spots, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))).astype(bool)
        holes |= spots
        holes |= (out < self.min_range) | (out > self.max_range)
        out[holes] = 0.0
        return out.astype(np.float32)
