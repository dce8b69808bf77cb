"""Pairing real and goal instances of one word with the Hungarian method."""

from __future__ import annotations

import math
from collections.abc import Collection

import numpy as np
from scipy.optimize import linear_sum_assignment

from paca.matching.instances import Instance

WEIGHTS = {
    "area": 1.0,
    "length": 3.0,
    "height": 1.0,
    "elongation": 2.0,
    "hu": 0.5,
    "core_fraction": 1.0,
    "core_offset": 2.0,
}
HEIGHT_FLOOR = 0.01  # metres added to both heights: depth noise on a 1 cm tall pen is not a size difference
# A real instance whose region overlaps a goal instance's this much (IoU; same camera) is in place there.
IN_PLACE_IOU = 0.5
IN_PLACE_BONUS = 1.0  # more than the shape terms of two look-alike instances differ by
KEEP_BONUS = 1.0  # the same, for the pairing the previous look of a task made (see `assign`)


def _shape_cost(a: Instance, b: Instance, scale: float = 1.0, core: bool = True) -> float:
    """Shape terms of two descriptors; `scale` is b's unit over a's (areas x scale^2, lengths x scale)."""
    w = WEIGHTS
    cost = w["area"] * abs(math.log(a.area / (b.area * scale**2)))
    # Length along the principal axis means something only where there is an axis: weighted by 1 - elongation.
    axis = 1.0 - max(a.elongation, b.elongation)
    cost += w["length"] * axis * abs(math.log(a.extent[0] / (b.extent[0] * scale)))
    cost += w["elongation"] * abs(a.elongation - b.elongation)
    cost += w["hu"] * float(np.abs(a.hu[:2] - b.hu[:2]).sum()) / max(1.0, float(np.abs(a.hu[0])))
    if core and a.core_fraction > 0 and b.core_fraction > 0:
        cost += w["core_fraction"] * abs(a.core_fraction - b.core_fraction)
        cost += w["core_offset"] * float(np.abs(a.core_offset - b.core_offset).sum())
    return cost


def descriptor_cost(real: Instance, goal: Instance, diagonal: float, travel_weight: float = 0.05) -> float:
    """Dissimilarity of two instances of the same word, independent of where they lie.

    Objects move between the real scene and the goal, so position cannot say which is which; what
    survives a rigid move is shape and size. Same-word instances (two apples, two pens) differ mainly
    in size, so the size terms carry the weight:

    - |log area ratio| (log so that twice and half cost the same);
    - |log length ratio|, the extent along the principal axis (sqrt(12 l1 + 1), exact for a bar),
      weight 3 times (1 - elongation): on a thin object (a pen 4 px wide at 256 px) area swings by
      25-50% with the width's pixel rounding while the length is good to a pixel in 50, so a 15%
      length gap (0.14 in log) costs 0.4 and outweighs that noise; a round shape has no axis (the
      "length" follows occlusion and the side walls a camera sees off-centre), hence the factor;
    - shape: elongation sqrt(l2/l1) and the first two log Hu moments (rotation-invariant form);
    - the core (the perceptual, feature-rich part of R(w)): its share of the region and its offset from
      the centroid in the principal frame, taken in absolute value so a 180-degree turn costs nothing.

    When both instances have a metric `footprint` (6-DoF: lifted through the real and the aligned goal
    depth onto the table plane), the area, length and shape terms are taken on the footprints instead:
    an oblique view makes near objects larger than far ones by more than the 15% two instances differ,
    the table-plane footprint does not. The object's height above the table adds
    |log((h_r + 1 cm) / (h_g + 1 cm))| (weight 1; the 1 cm keeps depth noise on flat cutlery from
    counting), and the core terms are left out: a core is defined in the image (an attention
    threshold, or an erosion by pixels), so its share of the region follows the apparent size, which
    is what the footprint removes. Weights bring each term to roughly unit scale for a clearly
    different pair. A small travel term (distance over the image diagonal, weight 0.05) only breaks
    ties between look-alike instances, e.g. two identical apples, in favour of the shorter total robot
    motion.
    """
    fr, fg = real.footprint, goal.footprint
    if fr is not None and fg is not None:
        cost = _shape_cost(fr.shape, fg.shape, fg.cell / fr.cell, core=False)
        # a footprint lifted through noisy depth can sit below the table plane: no height is zero height
        hr, hg = max(fr.height, 0.0), max(fg.height, 0.0)
        cost += WEIGHTS["height"] * abs(math.log((hr + HEIGHT_FLOOR) / (hg + HEIGHT_FLOOR)))
    else:
        cost = _shape_cost(real, goal)
    cost += travel_weight * float(np.linalg.norm(real.centroid - goal.centroid)) / diagonal
    return cost


def in_place_bonus(real: Instance, goal: Instance) -> float:
    """Keeps an object that already stands on a goal instance paired with it, where the goal has more.

    In the closed loop the goal stays fixed while the object moves onto it. Where the goal shows more
    instances than the table holds (two oranges drawn for one), any of them is a fine place, and shape
    alone can pair the placed orange with the other goal orange on the next look and send it away
    again; an object in place stays. With as many instances on both sides, shape and size still say
    which is which (a small apple standing where the goal wants the big one is not in place).
    """
    shared = real.intersection(goal)
    union = real.area + goal.area - shared
    overlap = shared / union if union else 0.0
    return IN_PLACE_BONUS if overlap >= IN_PLACE_IOU else 0.0


def assign(
    real: list[Instance], goal: list[Instance], shape: tuple[int, int], travel_weight: float = 0.05,
    keep: Collection[tuple[int, int]] = (),
) -> tuple[list[tuple[int, int, float]], list[int], list[int]]:
    """Minimum-cost one-to-one pairs (real, goal, cost), then the unpaired real and goal indices.

    The cost is `descriptor_cost`, less `in_place_bonus` where the goal has more instances than the
    table (so it can be negative for an object in place), less `KEEP_BONUS` for the (real, goal) pairs
    in `keep`: the previous look's pairing (`paca.matching.track.kept_pairs`). Why: two look-alike
    apples read a little larger or smaller from look to look, and paired afresh by shape each look,
    the pairing flipped, sending each apple to the other's place and back (a fruit table of the
    paper's scene swapped its apples on every one of four plans); what the first look paired stands
    unless the shapes now differ by more than the bonus.
    """
    if not real or not goal:
        return [], list(range(len(real))), list(range(len(goal)))
    diagonal = math.hypot(*shape)
    surplus = len(goal) > len(real)
    cost = np.array([[descriptor_cost(r, g, diagonal, travel_weight) - (in_place_bonus(r, g) if surplus else 0.0)
                      for g in goal] for r in real])
    for i, j in keep:
        cost[i, j] -= KEEP_BONUS
    rows, cols = linear_sum_assignment(cost)
    pairs = [(int(i), int(j), float(cost[i, j])) for i, j in zip(rows, cols, strict=True)]
    used_r, used_g = set(rows.tolist()), set(cols.tolist())
    return pairs, [i for i in range(len(real)) if i not in used_r], [j for j in range(len(goal)) if j not in used_g]
