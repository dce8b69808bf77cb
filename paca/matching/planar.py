"""3-DoF: planar rigid transform between a real and a goal instance in the image."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from paca.matching.instances import Instance


@dataclass
class PlanarFit:
    """x_goal = rotation @ x_real + translation in pixel coordinates [u, v]; theta is the image angle."""

    rotation: np.ndarray
    translation: np.ndarray
    theta: float
    score: float
    fitness: float
    rmse: float

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map (N, 2) real pixels to goal pixels."""
        return points @ self.rotation.T + self.translation


def rot2(theta: float) -> np.ndarray:
    """2-D rotation matrix."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def boundary_points(mask: np.ndarray, max_points: int = 2000) -> np.ndarray:
    """Outline pixels of a mask as (N, 2) [u, v]; ICP on outlines converges where filled masks stall."""
    m = mask.astype(np.uint8)
    edge = m & ~cv2.erode(m, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    vv, uu = np.nonzero(edge)
    pts = np.stack([uu, vv], axis=1).astype(np.float64)
    if len(pts) > max_points:
        pts = pts[np.linspace(0, len(pts) - 1, max_points).astype(int)]
    return pts


def rigid_fit_2d(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rotation and translation dst ~ R src + t (Kabsch/Umeyama without scale)."""
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    h = (src - cs).T @ (dst - cd)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ np.diag([1.0, d]) @ u.T
    return r, cd - r @ cs


def icp_2d(
    sets: list[tuple[np.ndarray, np.ndarray]],
    rotation: np.ndarray,
    translation: np.ndarray,
    iterations: int = 40,
    trim: float = 0.9,
    tol: float = 1e-4,
) -> tuple[np.ndarray, np.ndarray]:
    """Point-to-point ICP over several (source, target) sets sharing one rigid motion.

    Correspondences stay within a set (region outline to region outline, core to core); the worst
    (1 - trim) pairs are dropped each round so parts present on one side only do not drag the fit.
    """
    trees = [(src, cKDTree(dst), dst) for src, dst in sets if len(src) and len(dst)]
    r, t = rotation, translation
    for _ in range(iterations):
        srcs, dsts, dists = [], [], []
        for src, tree, dst in trees:
            moved = src @ r.T + t
            d, idx = tree.query(moved)
            srcs.append(src)
            dsts.append(dst[idx])
            dists.append(d)
        src_all, dst_all, d_all = np.concatenate(srcs), np.concatenate(dsts), np.concatenate(dists)
        keep = d_all <= np.quantile(d_all, trim)
        if keep.sum() < 3:
            break
        r_new, t_new = rigid_fit_2d(src_all[keep], dst_all[keep])
        step = abs(math.atan2(r_new[1, 0], r_new[0, 0]) - math.atan2(r[1, 0], r[0, 0])) + np.abs(t_new - t).sum()
        r, t = r_new, t_new
        if step < tol:
            break
    return r, t


def chamfer(a: np.ndarray, b: np.ndarray, cap: float) -> float:
    """Symmetric mean nearest-neighbour distance, each distance capped so outliers count but do not rule."""
    if not len(a) or not len(b):
        return 0.0
    da, _ = cKDTree(b).query(a)
    db, _ = cKDTree(a).query(b)
    return 0.5 * float(np.minimum(da, cap).mean() + np.minimum(db, cap).mean())


def candidate_angles(real_angle: float, goal_angle: float, elongation: float, isotropic: float = 0.8) -> list[float]:
    """Initial turns: the principal-axis difference and its 180-degree twin; eight turns for round shapes.

    A round outline has no reliable principal axis, so the outline/core fit has to choose among many.
    """
    base = goal_angle - real_angle
    angles = [base, base + math.pi]
    if elongation > isotropic:
        angles += [base + k * math.pi / 4 for k in (1, 2, 3, 5, 6, 7)]
    return angles


def fit_planar(
    real: Instance, goal: Instance, core_weight: float = 0.5, tolerance: float = 2.0, max_points: int = 2000
) -> PlanarFit:
    """Planar transform real -> goal: centroid + principal axis start, ICP refinement, best of the twins.

    The turn of an outline is known only up to 180 degrees (and not at all for round ones), so each
    candidate start is refined and the one with the lowest symmetric outline (+ core) residual wins.
    """
    src_b, dst_b = boundary_points(real.region, max_points), boundary_points(goal.region, max_points)
    src_c, dst_c = boundary_points(real.core, max_points // 2), boundary_points(goal.core, max_points // 2)
    use_core = len(src_c) >= 3 and len(dst_c) >= 3
    sets = [(src_b, dst_b)] + ([(src_c, dst_c)] if use_core else [])
    scale = math.sqrt(max(real.area, goal.area))
    best: PlanarFit | None = None
    for theta0 in candidate_angles(real.angle, goal.angle, max(real.elongation, goal.elongation)):
        r0 = rot2(theta0)
        t0 = goal.centroid - r0 @ real.centroid
        r, t = icp_2d(sets, r0, t0)
        score = chamfer(src_b @ r.T + t, dst_b, cap=0.25 * scale)
        if use_core:
            score += core_weight * chamfer(src_c @ r.T + t, dst_c, cap=0.25 * scale)
        if best is None or score < best.score - 1e-9:
            best = PlanarFit(r, t, math.atan2(r[1, 0], r[0, 0]), score, 0.0, 0.0)
    assert best is not None
    d, _ = cKDTree(dst_b).query(best.apply(src_b))
    inl = d <= tolerance
    best.fitness = float(inl.mean())
    best.rmse = float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else float("inf")
    best.theta = math.atan2(math.sin(best.theta), math.cos(best.theta))
    return best
