"""3-DoF: planar rigid transform between a real and a goal instance in the image."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from paca.matching.instances import Instance
from paca.matching.symmetry import CONTINUOUS, NONE, TWOFOLD


@dataclass
class PlanarFit:
    """x_goal = rotation @ x_real + translation in pixel coordinates [u, v]; theta is the image angle."""

    rotation: np.ndarray
    translation: np.ndarray
    theta: float
    score: float
    fitness: float
    rmse: float
    turn_observed: bool = True  # False: the pair is round (symmetry 0), so no turn was read from them (theta 0)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map (N, 2) real pixels to goal pixels."""
        return points @ self.rotation.T + self.translation


def rot2(theta: float) -> np.ndarray:
    """2-D rotation matrix."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def boundary_points(mask: np.ndarray, max_points: int = 2000, origin: tuple[int, int] = (0, 0)) -> np.ndarray:
    """Outline pixels of a mask as (N, 2) [u, v]; ICP on outlines converges where filled masks stall.

    `origin` (row, column) is where the mask lies in the frame, for a mask cut to an instance's box.
    """
    m = mask.astype(np.uint8)
    edge = m & ~cv2.erode(m, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    vv, uu = np.nonzero(edge)
    pts = np.stack([uu + origin[1], vv + origin[0]], axis=1).astype(np.float64)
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
    turn: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Point-to-point ICP over several (source, target) sets sharing one rigid motion.

    Correspondences stay within a set (region outline to region outline, core to core); the worst
    (1 - trim) pairs are dropped each round so parts present on one side only do not drag the fit.
    `turn=False` keeps `rotation` and solves the shift alone.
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
        if turn:
            r_new, t_new = rigid_fit_2d(src_all[keep], dst_all[keep])
        else:
            r_new, t_new = r, (dst_all[keep] - src_all[keep] @ r.T).mean(axis=0)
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


ISOTROPIC = 0.8  # elongation sqrt(l2/l1) above which an outline's principal axis is not trusted


def candidate_angles(real_angle: float, goal_angle: float, elongation: float,
                     isotropic: float = ISOTROPIC) -> list[float]:
    """Initial turns: the principal-axis difference and its 180-degree twin; eight turns for round shapes.

    A round outline has no reliable principal axis, so the outline/core fit has to choose among many.
    """
    base = goal_angle - real_angle
    angles = [base, base + math.pi]
    if elongation > isotropic:
        angles += [base + k * math.pi / 4 for k in (1, 2, 3, 5, 6, 7)]
    return angles


def fit_planar(
    real: Instance, goal: Instance, core_weight: float = 0.5, tolerance: float = 2.0, max_points: int = 2000,
    twin_share: float = 0.0, symmetry: int = NONE, size_ratio: float | None = None,
) -> PlanarFit:
    """Planar transform real -> goal: centroid + principal axis start, ICP refinement, best of the twins.

    The turn of an outline is known only up to 180 degrees (and not at all for round ones), so each
    candidate start is refined and the one with the lowest symmetric outline (+ core) residual wins.
    `symmetry` is the pair's measured order (paca.matching.symmetry): 0 keeps the fit without a turn
    (among near-equal residuals ICP picks a turn from noise, and a robot told to turn an apple by that
    never sees it "in place"); 2 asks the smaller of a turn and its half-turn twin, about the real
    centroid, so the place is the same. Where one outline's area is over `size_ratio` times the other's,
    the fit keeps its turn and puts centroid on centroid: a small outline fits a large one anywhere
    within it, and the cores or a ragged edge pull it towards one end, another from each look's region.
    """
    src_b, dst_b = (boundary_points(i.mask, max_points, i.origin) for i in (real, goal))
    src_c, dst_c = (boundary_points(i.core_mask, max_points // 2, i.origin) for i in (real, goal))
    use_core = len(src_c) >= 3 and len(dst_c) >= 3
    sets = [(src_b, dst_b)] + ([(src_c, dst_c)] if use_core else [])
    scale = math.sqrt(max(real.area, goal.area))

    def scored(r: np.ndarray, t: np.ndarray) -> float:
        score = chamfer(src_b @ r.T + t, dst_b, cap=0.25 * scale)
        if use_core:
            score += core_weight * chamfer(src_c @ r.T + t, dst_c, cap=0.25 * scale)
        return score

    fits = []
    for theta0 in candidate_angles(real.angle, goal.angle, max(real.elongation, goal.elongation)):
        r0 = rot2(theta0)
        r, t = icp_2d(sets, r0, goal.centroid - r0 @ real.centroid)
        fits.append(PlanarFit(r, t, math.atan2(r[1, 0], r[0, 0]), scored(r, t), 0.0, 0.0))
    best = min(fits, key=lambda f: f.score)
    if twin_share > 0:
        # Fits this close are the same evidence: ask for the smallest turn, so that re-observing an object
        # whose two ends the representations cannot tell apart does not turn it by a half-turn each time.
        alike = [f for f in fits if f.score <= best.score * (1 + twin_share)]
        best = min(alike, key=lambda f: abs(f.theta))
    if symmetry == CONTINUOUS:
        r, t = icp_2d(sets, np.eye(2), goal.centroid - real.centroid, turn=False)
        best = PlanarFit(r, t, 0.0, scored(r, t), 0.0, 0.0, turn_observed=False)
    elif symmetry == TWOFOLD and abs(math.atan2(math.sin(best.theta), math.cos(best.theta))) > math.pi / 2:
        r, t = -best.rotation, best.translation + 2.0 * best.rotation @ real.centroid
        best = PlanarFit(r, t, math.atan2(r[1, 0], r[0, 0]), scored(r, t), 0.0, 0.0)
    if size_ratio is not None and max(real.area, goal.area) > size_ratio * min(real.area, goal.area):
        # An orange drawn twice its size, say: from each look ICP slid the real one to another end of it,
        # and a robot chased the place 7 cm each look. The drawing says where, not how large.
        r, t = best.rotation, goal.centroid - best.rotation @ real.centroid
        best = PlanarFit(r, t, best.theta, scored(r, t), 0.0, 0.0, best.turn_observed)
    d, _ = cKDTree(dst_b).query(best.apply(src_b))
    inl = d <= tolerance
    best.fitness = float(inl.mean())
    best.rmse = float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else float("inf")
    best.theta = math.atan2(math.sin(best.theta), math.cos(best.theta))
    return best
