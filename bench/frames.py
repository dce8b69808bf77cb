"""One plan for the same table seen through frames of real cameras' sizes, against the model's own size.

The toy world's table through its 64 px camera, and through 848x480, 1280x720, 100x100 and 3840x2160
frames around the same view (`paca.scenes.camera.widened`): the model runs at its working size on
each frame's centre square, and masks, depth and poses come back on the frame's pixels. Prints each
stage's seconds, the ratio of the total to the 64 px frame's (run side by side), and how far each
pick lies from the 64 px frame's pick of the same object.

    python bench/frames.py [--modes 3dof,6dof] [--sizes 848x480,1280x720] [--steps 50] [--repeats 1]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import numpy as np
import torch

from paca.models import ModelSpec, load_models
from paca.rearrange import rearrange
from paca.scenes.world import world_prompt, world_scene

WORDS = ["apple", "orange", "plate"]


def plan(models, mode: str, frame: tuple[int, int] | None, steps: int, seed: int):
    scene = world_scene(WORDS, mode, seed, frame=frame)
    t0 = time.perf_counter()
    out = rearrange(models, world_prompt(WORDS, mode), scene.rgb, objects=WORDS, depth=scene.depth,
                    intrinsics=scene.intrinsics, mode=mode, seed=seed, steps=steps, goal_attempts=1)
    return time.perf_counter() - t0, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--modes", default="3dof,6dof")
    ap.add_argument("--sizes", default="100x100,848x480,1280x720,3840x2160")
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args()
    models = load_models(ModelSpec(model="toy", device="cpu"))
    sizes = [None] + [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    print(f"machine: {platform.machine()}, {torch.get_num_threads()} torch threads, torch {torch.__version__}; "
          f"toy model, {args.steps} steps, one goal, seed {args.seed}")
    print("| mode | frame | total (median) | x 64 px | invert | generate | match | pick vs 64 px (max) |")
    print("|---|---|---|---|---|---|---|---|")
    for mode in args.modes.split(","):
        base_total, base_picks = None, {}
        for frame in sizes:
            runs = [plan(models, mode, frame, args.steps, args.seed) for _ in range(args.repeats)]
            total = statistics.median(r[0] for r in runs)
            out = runs[-1][1]
            picks = {o.word: np.asarray(o.pick.position) for o in out.match.objects}
            if frame is None:
                base_total, base_picks = total, picks
            shared = [w for w in picks if w in base_picks]
            off = max((float(np.linalg.norm(picks[w] - base_picks[w])) for w in shared), default=float("nan"))
            t = out.timings
            name = "64x64" if frame is None else f"{frame[0]}x{frame[1]}"
            print(f"| {mode} | {name} | {total:.2f} s | {total / base_total:.2f} | {t['invert']:.2f} s | "
                  f"{t['generate']:.2f} s | {t['match']:.2f} s | {off * 1000:.1f} mm ({len(shared)} objects) |",
                  flush=True)


if __name__ == "__main__":
    main()
