"""Self-mismatch of every scene object's outline under turns: the measurements behind SYMMETRY_TOLERANCE.

For each kind, camera and pose, prints the worst share of the outline's area (affinely normalised, as
`paca.matching.symmetry` does for its continuous test) more than a pixel from itself turned by 45, 90
and 135 degrees ("turn"), the same under a half turn without normalisation ("half"), and the order the
matcher measures. Run: `python bench/symmetry.py` (a few seconds).

`--footprints` measures what `paca.matching.symmetry.footprint_order` rests on: the elongation (sqrt(l2/l1))
of every object's pick footprint, lifted through the table's depth, on random toy-world and paper tables at
64 px (exact regions, clean and noisy depth), per view, with how often its outline alone reads round.
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import cv2
import numpy as np

from paca.matching import describe, spatial
from paca.matching.config import MatchConfig
from paca.matching.fit import TableGeometry, depth_points_needed
from paca.matching.symmetry import (
    CONTINUOUS,
    CONTINUOUS_TURNS_DEG,
    FOOTPRINT_ROUND,
    ROUND_ELONGATION,
    SYMMETRY_TOLERANCE,
    _centred,
    self_mismatch,
)
from paca.matching.types import Intrinsics
from paca.scenes import make_scene, oblique_camera, top_down_camera
from paca.scenes.objects import KINDS
from paca.scenes.paper import PAPER_SCENES, paper_scene
from paca.scenes.world import world_scene

VIEWS = [
    ("top-down 64 px, 0.45 m", top_down_camera(64, height=0.45), [(0.0, 0.0, 0.3), (-0.16, -0.16, 0.4),
                                                                   (0.14, 0.12, 1.1)]),
    ("top-down 128 px, 0.45 m", top_down_camera(128, height=0.45), [(0.0, 0.0, 0.3), (-0.16, -0.16, 0.4)]),
    ("top-down 256 px, 0.35 m", top_down_camera(256, height=0.35), [(0.0, 0.0, 0.3), (-0.08, 0.1, 1.0)]),
    ("oblique 45° 64 px, 0.45 m", oblique_camera(64, tilt_deg=45, distance=0.45), [(0.0, 0.0, 0.3), (-0.1, -0.08, 0.4),
                                                                                 (0.1, 0.1, 1.1)]),
    ("oblique 45° 256 px, 0.45 m", oblique_camera(256, tilt_deg=45, distance=0.45), [(0.0, 0.0, 0.3),
                                                                                   (-0.1, 0.1, 1.0)]),
]


def measure(mask: np.ndarray) -> tuple[float, float, int]:
    inst = describe("x", 0, mask, np.zeros_like(mask))
    turn = float("nan")
    if inst.elongation >= ROUND_ELONGATION:
        canvas, centre = _centred(mask, isotropic=True)
        turn = max(self_mismatch(canvas, centre, t) for t in CONTINUOUS_TURNS_DEG)
    canvas, centre = _centred(mask, isotropic=False)
    return turn, self_mismatch(canvas, centre, 180.0), inst.symmetry


def main() -> None:
    print(f"tolerance {SYMMETRY_TOLERANCE}; turn: nan = elongation below {ROUND_ELONGATION} (never round)")
    for name, camera, poses in VIEWS:
        print(f"\n{name}")
        print(f"{'kind':10s} " + "  ".join(f"{'turn':>5s} {'half':>5s} o" for _ in poses))
        for word in KINDS:
            cells = []
            for pose in poses:
                scene = make_scene([word], camera=camera, seed=1, poses=[pose], margin_px=0)
                turn, half, order = measure(scene.masks[word][0])
                cells.append(f"{turn:5.3f} {half:5.3f} {order}")
            print(f"{word:10s} " + "  ".join(cells))


def footprints(tables: int = 40) -> None:
    """Pick footprints' elongation per view and word; half the tables the paper's scenes, half the toy world's."""
    cfg = MatchConfig()
    kernel = np.ones((3, 3), np.uint8)
    print(f"pick footprints' sqrt(l2/l1), {tables} tables per view and depth; FOOTPRINT_ROUND {FOOTPRINT_ROUND}")
    for view in ("3dof", "6dof"):
        rows: dict[str, list[tuple[float, bool]]] = defaultdict(list)
        for noise in (False, True):
            for i in range(tables):
                scene = (paper_scene(sorted(PAPER_SCENES)[i % 3], view, 900 + i, noise=noise) if i % 2
                         else world_scene(None, view, 700 + i, noise=noise))
                k = Intrinsics(*scene.intrinsics)
                objects = np.any([np.any(m, axis=0) for m in scene.masks.values()], axis=0)
                geo = TableGeometry(k, scene.depth, ~objects, cfg)
                for word, masks in scene.masks.items():
                    for j, mask in enumerate(masks):
                        if mask.sum() < 3:
                            continue
                        inst = describe(word, j, mask, cv2.erode(mask.astype(np.uint8), kernel).astype(bool))
                        fp = spatial.footprint(inst, scene.depth, k, geo.plane, cfg.footprint_cell,
                                               depth_points_needed(inst, cfg), fill=True)
                        if fp is not None:
                            rows[word].append((fp.shape.elongation, inst.symmetry == CONTINUOUS))
        print(f"\n{view}\n{'kind':10s} {'n':>3s} {'min':>5s} {'median':>6s} {'max':>5s} outline round")
        for word, vals in sorted(rows.items()):
            e = np.array([v[0] for v in vals])
            print(f"{word:10s} {len(e):3d} {e.min():5.2f} {np.median(e):6.2f} {e.max():5.2f} "
                  f"{sum(v[1] for v in vals)}/{len(vals)}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--footprints", action="store_true", help="pick footprints' elongation instead")
    ap.add_argument("--tables", type=int, default=40, help="tables per view and depth for --footprints")
    args = ap.parse_args()
    footprints(args.tables) if args.footprints else main()
