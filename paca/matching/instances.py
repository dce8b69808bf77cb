"""Instances of one word: connected components of its region, each with a shape descriptor."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class Instance:
    """One connected component of a word's region, with its core and pose-free shape statistics.

    Pixel coordinates are (u, v) = (column, row). `angle` is the principal axis direction in the image,
    defined up to pi; `core_offset` is the core centroid in the principal frame over sqrt(area), in
    absolute values so that it does not depend on that pi ambiguity.
    """

    word: str
    index: int
    region: np.ndarray
    core: np.ndarray
    area: int
    centroid: np.ndarray
    covariance: np.ndarray
    angle: float
    elongation: float
    hu: np.ndarray
    core_fraction: float
    core_offset: np.ndarray

    @property
    def pixels(self) -> np.ndarray:
        """All region pixels as (N, 2) float [u, v]."""
        vv, uu = np.nonzero(self.region)
        return np.stack([uu, vv], axis=1).astype(np.float64)

    @property
    def core_pixels(self) -> np.ndarray:
        """Core pixels as (N, 2) float [u, v]."""
        vv, uu = np.nonzero(self.core)
        return np.stack([uu, vv], axis=1).astype(np.float64)

    @property
    def descriptor(self) -> np.ndarray:
        """[log area, elongation, hu1, hu2, core fraction, |core offset| along, across the axis]."""
        return np.concatenate(
            [[math.log(self.area), self.elongation], self.hu[:2], [self.core_fraction], self.core_offset]
        )


def principal_axes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Centroid, covariance, principal angle (mod pi) and elongation sqrt(l2/l1) of a 2-D point set."""
    centroid = points.mean(axis=0)
    d = points - centroid
    cov = d.T @ d / max(len(points), 1)
    angle = 0.5 * math.atan2(2.0 * cov[0, 1], cov[0, 0] - cov[1, 1])
    evals = np.linalg.eigvalsh(cov)
    elongation = math.sqrt(max(evals[0], 0.0) / evals[1]) if evals[1] > 1e-12 else 1.0
    return centroid, cov, angle, elongation


def _log_hu(mask: np.ndarray) -> np.ndarray:
    hu = cv2.HuMoments(cv2.moments(mask.astype(np.uint8), binaryImage=True)).ravel()
    return -np.sign(hu) * np.log10(np.abs(hu) + 1e-30)


def describe(word: str, index: int, region: np.ndarray, core: np.ndarray) -> Instance:
    """Build an Instance from one component's region and core masks."""
    vv, uu = np.nonzero(region)
    pts = np.stack([uu, vv], axis=1).astype(np.float64)
    centroid, cov, angle, elongation = principal_axes(pts)
    core = core & region
    core_area = int(core.sum())
    offset = np.zeros(2)
    if core_area:
        cv_, cu = np.nonzero(core)
        rel = np.array([cu.mean(), cv_.mean()]) - centroid
        c, s = math.cos(angle), math.sin(angle)
        offset = np.abs(np.array([c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]])) / math.sqrt(len(pts))
    return Instance(
        word,
        index,
        region,
        core,
        len(pts),
        centroid,
        cov,
        angle,
        elongation,
        _log_hu(region),
        core_area / len(pts),
        offset,
    )


def split_instances(word: str, region: np.ndarray, core: np.ndarray | None, min_area: int = 20) -> list[Instance]:
    """Connected components (8-connected) of `region` at least `min_area` pixels, in raster order.

    Specks smaller than min_area are attention noise, not objects; they are dropped.
    """
    region = np.asarray(region, dtype=bool)
    core = np.zeros_like(region) if core is None else np.asarray(core, dtype=bool)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(region.astype(np.uint8), connectivity=8)
    out: list[Instance] = []
    for label in range(1, count):
        if stats[label, cv2.CC_STAT_AREA] < min_area:
            continue
        comp = labels == label
        out.append(describe(word, len(out), comp, core & comp))
    return out
