"""Self-mismatch of every scene object's outline under turns: the measurements behind SYMMETRY_TOLERANCE.

For each kind, camera and pose, prints the worst share of the outline's area (affinely normalised, as
`paca.matching.symmetry` does for its continuous test) more than a pixel from itself turned by 45, 90
and 135 degrees ("turn"), the same under a half turn without normalisation ("half"), and the order the
matcher measures. Run: `python bench/symmetry.py` (a few seconds).
"""

from __future__ import annotations

import numpy as np

from paca.matching import describe
from paca.matching.symmetry import CONTINUOUS_TURNS_DEG, ROUND_ELONGATION, SYMMETRY_TOLERANCE, _centred, self_mismatch
from paca.scenes import make_scene, oblique_camera, top_down_camera
from paca.scenes.objects import KINDS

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


if __name__ == "__main__":
    main()
