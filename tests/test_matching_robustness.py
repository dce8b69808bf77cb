"""The matcher on representations that mean nothing (the tiny model's): a result or an InputError, never a crash."""

import numpy as np
import pytest

from paca.errors import InputError
from paca.goal import generate_goal
from paca.matching import match
from paca.real import invert_real
from paca.scenes import make_scene, oblique_camera, top_down_camera

WORDS = ["apple", "orange", "plate"]


def reps(result) -> dict:
    return {w: {"region": r.region, "core": r.core} for w, r in result.objects.items()}


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("mode", ["3dof", "6dof"])
def test_noise_representations_give_a_result_or_an_input_error(tiny, mode, seed):
    cam = oblique_camera(64) if mode == "6dof" else top_down_camera(64)
    scene = make_scene(", ".join(WORDS), camera=cam, seed=seed)
    goal = generate_goal(tiny, "apple, orange, plate", WORDS, mode=mode, image=scene.rgb, steps=3, height=64,
                         width=64, depth=True, seed=seed)
    real = invert_real(tiny, scene.rgb, "apple, orange, plate", WORDS, mode=mode, steps=3)
    for tau in (0.3, 0.7):
        g = {w: {"region": r.mid >= tau, "core": r.core} for w, r in goal.objects.items()}
        try:
            res = match(g, reps(real), mode=mode, real_depth=scene.depth, goal_depth=goal.depth,
                        intrinsics=scene.intrinsics)
        except InputError as exc:
            assert exc.field
            continue
        for m in res.objects:
            assert np.all(np.isfinite(m.transform)) and 0.0 <= m.fitness <= 1.0
