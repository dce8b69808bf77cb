"""Pairing real and goal instances of one word with the Hungarian method."""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment

from paca.matching.instances import Instance

WEIGHTS = {"area": 1.0, "elongation": 2.0, "hu": 0.5, "core_fraction": 1.0, "core_offset": 2.0}


def descriptor_cost(real: Instance, goal: Instance, diagonal: float, travel_weight: float = 0.05) -> float:
    """Dissimilarity of two instances of the same word, independent of where they lie.

    Objects move between the real scene and the goal, so position cannot say which is which; what
    survives a rigid move in the image is shape: |log area ratio| (size; log so that twice and half
    cost the same), elongation sqrt(l2/l1) and the first two log Hu moments (rotation-invariant form),
    and the core (the perceptual, feature-rich part of R(w)): its share of the region and its offset from
    the centroid in the principal frame, taken in absolute value so a 180-degree turn costs nothing.
    Weights bring each term to roughly unit scale for a clearly different pair. A small travel term
    (distance over the image diagonal, weight 0.05) only breaks ties between look-alike instances,
    e.g. two identical apples, in favour of the shorter total robot motion.
    """
    w = WEIGHTS
    cost = w["area"] * abs(math.log(real.area / goal.area))
    cost += w["elongation"] * abs(real.elongation - goal.elongation)
    cost += w["hu"] * float(np.abs(real.hu[:2] - goal.hu[:2]).sum()) / max(1.0, float(np.abs(real.hu[0])))
    if real.core_fraction > 0 and goal.core_fraction > 0:
        cost += w["core_fraction"] * abs(real.core_fraction - goal.core_fraction)
        cost += w["core_offset"] * float(np.abs(real.core_offset - goal.core_offset).sum())
    cost += travel_weight * float(np.linalg.norm(real.centroid - goal.centroid)) / diagonal
    return cost


def assign(
    real: list[Instance], goal: list[Instance], shape: tuple[int, int], travel_weight: float = 0.05
) -> tuple[list[tuple[int, int, float]], list[int], list[int]]:
    """Minimum-cost one-to-one pairs (real, goal, cost), then the unpaired real and goal indices."""
    if not real or not goal:
        return [], list(range(len(real))), list(range(len(goal)))
    diagonal = math.hypot(*shape)
    cost = np.array([[descriptor_cost(r, g, diagonal, travel_weight) for g in goal] for r in real])
    rows, cols = linear_sum_assignment(cost)
    pairs = [(int(i), int(j), float(cost[i, j])) for i, j in zip(rows, cols, strict=True)]
    used_r, used_g = set(rows.tolist()), set(cols.tolist())
    return pairs, [i for i in range(len(real)) if i not in used_r], [j for j in range(len(goal)) if j not in used_g]
