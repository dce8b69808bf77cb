"""The committed `toy` model does the method's job on toy-world scenes it never saw.

`bench/toy.py` measures the same things at scale; these few scenes keep a regression in the model,
the capture or the matcher from passing unnoticed.
"""

import contextlib

import numpy as np
import pytest
from scipy import ndimage

from paca.goal import GoalResult, generate_goal
from paca.goal.generate import goal_depth
from paca.models import ModelSpec, load_models
from paca.real import invert_real
from paca.rearrange import rearrange
from paca.scenes import objects_in_place, pick_and_place
from paca.scenes.world import colour_segmentation, iou, world_pair, world_prompt, world_scene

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
    # bench/toy.py measures 0.66 / 0.64 on 100 scenes per view; random-weight maps score ~0.1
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


def _reachable(image: np.ndarray, words: list[str], table: np.ndarray, min_pixels: int = 12) -> bool:
    """Each word shows as exactly one blob of its colour, on the real table: a goal the loop can reach.

    The oblique view shows the floor beyond the table; a goal that draws an object there has no place a
    robot can put it.
    """
    masks = colour_segmentation(image, words)
    once = all(int((np.bincount(ndimage.label(masks[w])[0].ravel())[1:] >= min_pixels).sum()) == 1 for w in words)
    return once and all(table[masks[w]].mean() >= 0.95 for w in words)


@pytest.mark.parametrize("mode", ["3dof", "6dof"])
def test_executing_the_plan_brings_the_objects_to_their_goal_positions(toy, mode):
    """The closed loop in-process: plan, move each object as the sim robot does, re-observe, up to 3 times.

    Goals are samples: some merge two objects or draw one twice (`bench/toy.py` counts how often).
    The loop is judged against the first of a few goal seeds that draws each object once, on the table.
    """
    scene = world_scene(["apple", "plate"], mode, UNSEEN + 50)
    prompt = world_prompt(scene.words, mode)
    kw = dict(objects=scene.words, depth=scene.depth, intrinsics=scene.intrinsics, mode=mode)
    goals = (generate_goal(toy, prompt, scene.words, seed=seed, mode=mode, image=scene.rgb, steps=50,
                           height=64, width=64, depth=mode == "6dof") for seed in range(6))
    goal = next((g for g in goals if _reachable(g.image, scene.words, scene.depth_clean > 0)), None)
    assert goal is not None, "none of 6 goals drew the apple and the plate once each, on the table"
    plan = rearrange(toy, prompt, scene.rgb, goal=goal, **kw)
    first = {m.word: np.hypot(m.delta["x"], m.delta["y"]) for m in plan.match.objects}
    assert set(first) == set(scene.words) and max(first.values()) > 0.05, first
    for _ in range(3):  # re-observations, as bench/toy.py allows
        if plan.done:
            break
        taken: dict = {}
        for m in plan.match.objects:  # as the sim robot does
            with contextlib.suppress(KeyError):  # a spurious instance: nothing of its word at its pick position
                scene, _ = pick_and_place(scene, m.word, m.pick.position, np.asarray(m.transform), taken,
                                                  (m.word, m.instance))
        plan = rearrange(toy, prompt, scene.rgb, goal=plan.goal, **kw)
    entries = [(m.word, m.pick.position, ok) for m, ok in zip(plan.match.objects, plan.within, strict=True)]
    report = [(m.word, m.instance, {k: round(v, 3) for k, v in m.delta.items()}) for m in plan.match.objects]
    placed = objects_in_place(scene, entries)
    if mode == "3dof":
        # Within 2 cm on the table and 10 degrees, as re-observation judges it (round objects report no turn).
        assert all(placed), report
    else:
        # 6-DoF ends about three in five objects in place (bench/RESULTS.md): here one at least, and every
        # object within a quarter of its first distance from where the goal has it.
        final = {m.word: np.hypot(m.delta["x"], m.delta["y"]) for m in plan.match.objects}
        assert any(placed) and all(final[w] <= 0.25 * first[w] for w in first), (report, first)


@pytest.mark.parametrize("mode", ["3dof", "6dof"])
def test_the_loop_brings_the_objects_to_a_known_goal_layout(toy, mode):
    """A rendered goal layout as the goal (its representation by inversion, its depth by the depth
    model, as a generated goal's would be): after the loop each object stands where the layout has it."""
    real, target = world_pair(["apple", "book", "plate"], mode, seed=UNSEEN + 76)
    prompt = world_prompt(real.words, mode)
    reps = invert_real(toy, target.rgb, prompt, real.words, mode=mode).objects
    goal = GoalResult(image=target.rgb, seed=0, objects=reps,
                      depth=goal_depth(toy, target.rgb, 0) if mode == "6dof" else None)
    kw = dict(objects=real.words, depth=real.depth, intrinsics=real.intrinsics, mode=mode, goal=goal)
    scene, plan = real, rearrange(toy, prompt, real.rgb, **kw)
    start = [float(np.hypot(o.x - t.x, o.y - t.y)) for o, t in zip(real.objects, target.objects, strict=True)]
    assert max(start) > 0.1, start
    for _ in range(3):
        if plan.done:
            break
        taken: dict = {}
        for m, ok in zip(plan.match.objects, plan.within, strict=True):
            if not ok:
                with contextlib.suppress(KeyError):
                    scene, _ = pick_and_place(scene, m.word, m.pick.position, np.asarray(m.transform), taken,
                                                  (m.word, m.instance))
        plan = rearrange(toy, prompt, scene.rgb, **kw)
    errors = [round(float(np.hypot(o.x - t.x, o.y - t.y)), 3) for o, t in zip(scene.objects, target.objects,
                                                                              strict=True)]
    # Metres on the table, against the layout's true poses: most objects at the goal, none left behind.
    assert sorted(errors)[1] <= 0.03 and all(e < 0.5 * s for e, s in zip(errors, start, strict=True)), (errors, start)
