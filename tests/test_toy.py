"""The committed `toy` model does the method's job on toy-world scenes it never saw.

`bench/toy.py` measures the same things at scale; these few scenes keep a regression in the model,
the capture or the matcher from passing unnoticed.
"""

import contextlib

import numpy as np
import pytest

from paca.goal import generate_goal
from paca.models import ModelSpec, load_models
from paca.real import invert_real
from paca.rearrange import rearrange
from paca.scenes import objects_in_place, pick_and_place
from paca.scenes.world import colour_segmentation, iou, world_prompt, world_scene

UNSEEN = 2**31 + 900  # training draws its layout seeds below 2**31


@pytest.fixture(scope="module")
def toy():
    return load_models(ModelSpec(model="toy", device="cpu"))


@pytest.mark.parametrize("mode", ["3dof", "6dof"])
def test_attention_finds_the_objects_of_an_inverted_real_scene(toy, mode):
    ious = []
    for i in range(3):
        scene = world_scene(None, mode, UNSEEN + i)
        real = invert_real(toy, scene.rgb, world_prompt(scene.words, mode), scene.words, mode=mode)
        ious += [iou(real.objects[w].region, np.any(scene.masks[w], axis=0)) for w in scene.words]
    # bench/toy.py measures ~0.47 on 100 scenes per view; random-weight maps score ~0.1
    assert np.mean(ious) >= 0.3, ious


def test_goal_draws_a_plate_where_its_attention_says(toy):
    """The toy model draws large objects reliably; small ones it often leaves out (bench/RESULTS.md)."""
    words = ["apple", "banana", "plate"]
    scores = []
    for seed in range(2):
        goal = generate_goal(toy, world_prompt(words, "3dof"), words, seed=seed, height=64, width=64)
        plate = colour_segmentation(goal.image, words)["plate"]
        assert plate.sum() >= 100, int(plate.sum())  # a plate covers 300 to 600 of the 4096 pixels
        scores.append(iou(goal.objects["plate"].region, plate))
    assert min(scores) >= 0.5, scores


def test_executing_the_plan_brings_the_objects_to_their_goal_positions(toy):
    """The closed loop in-process: plan, move each object as the sim robot does, re-observe, twice."""
    scene = world_scene(["apple", "orange", "plate"], "3dof", UNSEEN + 50)
    prompt = world_prompt(scene.words, "3dof")
    kw = dict(objects=scene.words, depth=scene.depth, intrinsics=scene.intrinsics, mode="3dof", seed=0)
    plan = rearrange(toy, prompt, scene.rgb, **kw)
    first = {m.word: np.hypot(m.delta["x"], m.delta["y"]) for m in plan.match.objects}
    assert set(first) == set(scene.words) and max(first.values()) > 0.05, first
    for _ in range(2):
        taken: set = set()
        for m in plan.match.objects:  # as the sim robot does
            with contextlib.suppress(KeyError):  # a spurious instance: nothing of its word at its pick position
                scene, _ = pick_and_place(scene, m.word, m.pick.position, np.asarray(m.transform), taken)
        plan = rearrange(toy, prompt, scene.rgb, goal=plan.goal, **kw)
    entries = [(m.word, m.pick.position, ok) for m, ok in zip(plan.match.objects, plan.within, strict=True)]
    report = [(m.word, m.instance, {k: round(v, 3) for k, v in m.delta.items()}) for m in plan.match.objects]
    # Within 2 cm and 10 degrees, as re-observation judges it (round objects report no turn).
    assert all(objects_in_place(scene, entries)), report
