"""Rotational symmetry of an outline, measured: whether an object has a turn to make, and modulo what.

A disc fits itself under any turn, a bar or a box under a half turn: the turn a fit reads from such an
outline is noise, and a robot judged by it never sees the object "in place". Each instance gets one
order, measured once from its outline: 0 (continuous: no turn to make), 2 (twofold: turns count modulo a
half turn), 1 (none). The matcher builds its transform by it and `paca.rearrange.within_tolerance`
judges the turn by it, so both agree.

The outline is the instance's image region. Seen obliquely, or near the edge of a top-down view, an
upright cylinder's outline is an ellipse stretched by the camera's tilt and by its visible side; to
first order that is an affine squash, so the continuous test compares the outline after its second
moments are made isotropic (an elongated shape is never called round). The twofold test needs no such
normalisation: a squashed disc, bar or box still fits itself under a half turn.

`SYMMETRY_TOLERANCE` was measured on the scene generator's objects (`python bench/symmetry.py` prints
the table): under turns of 45, 90 and 135 degrees, discs (apple, orange, lemon, plate, bowl, cup) leave
at most 0.035 of their area more than a pixel from their turned selves at 64 px (top-down and 45-degree
oblique) and 0.047 at 128-256 px top-down; a mug's handle leaves 0.058-0.12 at 256 px, boxes (book,
mouse) 0.08 or more from 128 px. Under a half turn pens, staplers and most boxes leave under 0.04, a
mug 0.058-0.12 at 256 px, forks, spoons and bananas 0.06 or more. 0.05 separates these. What it does
not separate: what is below the image's resolution (a mug's handle is 3 px at 64 px and reads round,
as do an 8 x 5 px mouse and, once in the table above, a 64 px banana), and the perspective taper of
tall objects close to a 256 px camera (an apple or a cup seen obliquely at 0.45 m leaves 0.06-0.08,
so reads twofold; a book's near edge is longer than its far one, so it reads as having no symmetry).

The outline's detail is the model's, not the camera's: a region the toy model drew at 64 px and a
camera's 848x480 frame maps back is a 64 px blob bilinearly stretched 7.5 times, whose wobbles are
several frame pixels wide, so at the frame's pixels a drawn cup never fits itself within one pixel.
`detail` (the model's working pixels per frame pixel, `paca.framing.Framing.scale`) shrinks the outline
back to the resolution it was drawn at before it is judged, where the tolerance above was measured; at
1 (a frame the model sees at its own size or larger) nothing changes.

Below the outline's resolution a top-down view's depth still tells: lifted onto the table, the real
object's pick footprint (`paca.matching.spatial.footprint`) is its top seen from above, free of the
squash the continuous test undoes, so an elongated one is not round (`footprint_order`). Measured with
`python bench/symmetry.py --footprints` (40 random toy-world and paper tables per view and depth, 64 px,
each object's exact region, clean and noisy depth), sqrt(l2/l1) of the footprint seen from above is
0.74-0.99 for every round object (plate, apple, orange, cup, mug) and 0.55-0.63 for a mouse, whose outline
reads round on 4 of 12 tables; 0.7 parts them. Seen obliquely (6-DoF) they do not part (a cup 0.62, a
plate 0.73, a mouse up to 0.74), so the rule is 3-DoF's, whose views are top-down. With the toy model's
own regions on the physics engine's frames the mouse reads round every time (16 of 16, footprint
0.58-0.61; round objects 0.85 or more). A footprint under 0.45 (pens, forks, knives, staplers: 0.05-0.42)
behind an outline that reads round is a region drawn as a blob over a bar: its outline holds no turn to
read, and asking one made the physics arm chase noise (`bench/RESULTS.md`), so those keep the outline's
reading, as does a region that cuts its object (`paca.matching.spatial.cut_by_region`: a lens of a plate).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

SYMMETRY_TOLERANCE = 0.05  # share of the outline's area more than `slack` pixels from its turned self
FOOTPRINT_ROUND = 0.7  # a top-down pick footprint's sqrt(l2/l1) below which the object is not round
FOOTPRINT_THIN = 0.45  # and above which its round outline is the object's, not a blob over a bar (module doc)
ROUND_ELONGATION = 0.5  # sqrt(l2/l1) below which an outline is elongated, never round (perspective: 0.63-0.95)
CONTINUOUS_TURNS_DEG = (45.0, 90.0, 135.0)
NONE, CONTINUOUS, TWOFOLD = 1, 0, 2
ORDERS = (CONTINUOUS, NONE, TWOFOLD)


def _centred(mask: np.ndarray, isotropic: bool) -> tuple[np.ndarray, float]:
    """The mask on a square canvas centred on its centroid (optionally with isotropic second moments)."""
    vv, uu = np.nonzero(mask)
    pts = np.stack([uu, vv], axis=1).astype(np.float64)
    c = pts.mean(axis=0)
    d = pts - c
    a = np.eye(2)
    if isotropic:
        w, v = np.linalg.eigh(d.T @ d / len(d) + 1e-9 * np.eye(2))
        a = v @ np.diag(np.sqrt(math.sqrt(w[0] * w[1]) / w)) @ v.T  # determinant 1: the area is kept
    r = math.ceil(float(np.linalg.norm(d @ a.T, axis=1).max())) + 4
    warp = np.hstack([a, (np.array([r, r]) - a @ c)[:, None]]).astype(np.float32)
    out = cv2.warpAffine(mask.astype(np.float32), warp, (2 * r + 1, 2 * r + 1), flags=cv2.INTER_LINEAR) > 0.5
    return out, float(r)


def self_mismatch(canvas: np.ndarray, centre: float, turn_deg: float, slack: float = 1.0) -> float:
    """Share of the shape and its turned self that lies more than `slack` pixels from the other."""
    size = canvas.shape[1], canvas.shape[0]
    rot = cv2.getRotationMatrix2D((centre, centre), turn_deg, 1.0)
    turned = cv2.warpAffine(canvas.astype(np.float32), rot, size, flags=cv2.INTER_LINEAR) > 0.5
    far_a = cv2.distanceTransform((~canvas).astype(np.uint8), cv2.DIST_L2, 5) > slack
    far_b = cv2.distanceTransform((~turned).astype(np.uint8), cv2.DIST_L2, 5) > slack
    total = int(canvas.sum()) + int(turned.sum())
    return (int(np.count_nonzero(turned & far_a)) + int(np.count_nonzero(canvas & far_b))) / max(total, 1)


def at_detail(mask: np.ndarray, detail: float) -> np.ndarray:
    """The mask at `detail` of its pixels per side (area-averaged, then half covered), unchanged at >= 1."""
    mask = np.asarray(mask, dtype=bool)
    if detail >= 1.0:
        return mask
    h, w = mask.shape
    size = (max(1, round(w * detail)), max(1, round(h * detail)))
    return cv2.resize(mask.astype(np.float32), size, interpolation=cv2.INTER_AREA) >= 0.5


def symmetry_order(mask: np.ndarray, elongation: float, slack: float = 1.0,
                   tolerance: float = SYMMETRY_TOLERANCE, detail: float = 1.0) -> int:
    """0 if the outline fits itself under every tested turn, 2 under a half turn, else 1 (see module doc).

    `elongation` is the outline's at the frame's pixels (a squash survives the shrink to `detail`).
    """
    mask = at_detail(mask, detail)
    if int(mask.sum()) < 3:
        return NONE  # a speck shows no shape: nothing to excuse its turn by
    if elongation >= ROUND_ELONGATION:
        canvas, centre = _centred(mask, isotropic=True)
        if max(self_mismatch(canvas, centre, t, slack) for t in CONTINUOUS_TURNS_DEG) <= tolerance:
            return CONTINUOUS
    canvas, centre = _centred(mask, isotropic=False)
    return TWOFOLD if self_mismatch(canvas, centre, 180.0, slack) <= tolerance else NONE


def pair_symmetry(a: int, b: int) -> int:
    """The order a turn between two outlines is known modulo: a round one on either side hides it."""
    if CONTINUOUS in (a, b):
        return CONTINUOUS
    return TWOFOLD if TWOFOLD in (a, b) else NONE


def footprint_order(real: int, goal: int, footprint_elongation: float | None) -> int:
    """The pair's order (`pair_symmetry`), but twofold where the real outline reads round and the real
    object's footprint seen from above is elongated (module doc).

    The goal, drawn of the same object at the same detail, reads round for the same reason, so the pair is
    twofold whatever the goal's outline says (a squashed disc fits itself under a half turn too). Where the
    real outline already shows an axis and only the goal's reads round, the goal's blob holds no turn to
    read, and the pair stays round as before.
    """
    if real == CONTINUOUS and footprint_elongation is not None and \
            FOOTPRINT_THIN <= footprint_elongation < FOOTPRINT_ROUND:
        return TWOFOLD
    return pair_symmetry(real, goal)


def fold_turn(theta: float, order: int) -> float:
    """The smallest turn equivalent to `theta` (radians) for an outline of symmetry `order`."""
    if order == CONTINUOUS:
        return 0.0
    period = math.pi if order == TWOFOLD else 2.0 * math.pi
    return theta - period * round(theta / period)
