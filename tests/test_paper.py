"""bench/paper.py's pieces on a few seeded tables: the judge on engine renders, the scoring, one served pair."""

from __future__ import annotations

import importlib
import os
import random
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy import ndimage
from scipy.stats import binomtest

from apps.sim.physics.world import PhysicsWorld
from paca.scenes.objects import COLOURS
from paca.scenes.paper import (
    PAPER_SCENES,
    expected_counts,
    object_reading,
    paper_scene,
    paper_words,
    read_instances,
    sees_table,
)
from paca.scenes.world import world_scene

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
paper = importlib.import_module("paper")
SEED = 2**31 + 77_000


def test_scenes_are_seeded_and_hold_the_papers_objects():
    for name, options in PAPER_SCENES.items():
        words = paper_words(name, SEED)
        assert tuple(words) in options and len(words) == 3
        a, b = paper_scene(name, "3dof", SEED), paper_scene(name, "3dof", SEED)
        assert [(o.word, o.x, o.y) for o in a.objects] == [(o.word, o.x, o.y) for o in b.objects]
    assert {w for opts in PAPER_SCENES["office"] for w in opts} == {"mug", "keyboard", "mouse"}


@pytest.mark.parametrize(("mode", "tolerance_m"), [("3dof", 0.008), ("6dof", 0.025)])
def test_the_judge_finds_every_object_of_an_engine_render_where_the_engine_has_it(mode, tolerance_m):
    for name in PAPER_SCENES:
        scene = paper_scene(name, mode, SEED)
        with PhysicsWorld.from_scene(scene) as world:
            frame = world.render(scene.camera)
        reading = read_instances(frame.rgb, expected_counts(scene), scene.camera, scene.table_size)
        assert reading.counts_agree, (name, reading.verdict)
        for word, blobs in reading.blobs.items():
            truth = [object_reading(o)[0] for o in scene.objects if o.word == word]
            for i, j in paper.pair_up(truth, [b.centre for b in blobs]):
                assert np.linalg.norm(truth[i] - blobs[j].centre) < tolerance_m, (name, word)


def test_the_judge_reads_an_oblique_object_where_it_stands_not_nearer_the_camera():
    """An oblique view's near pixels cover less table: read them unweighted and a keyboard sits 2 cm near."""
    errors: dict[str, list[float]] = {"keyboard": [], "mug": [], "mouse": []}
    for seed in range(SEED, SEED + 8):
        scene = paper_scene("office", "6dof", seed)
        reading = read_instances(scene.rgb, expected_counts(scene), scene.camera, scene.table_size)
        for obj in scene.objects:
            errors[obj.word].append(float(np.linalg.norm(reading.blobs[obj.word][0].centre - object_reading(obj)[0])))
    for word, e in errors.items():
        assert np.mean(e) < 0.008, (word, e)  # a pixel at the table's far edge is 1 cm


def test_one_grey_piece_read_as_the_others_kind_is_unsure_but_a_piece_drawn_twice_is_not():
    confused = paper_scene("dining", "6dof", SEED + 2)  # a fork and a knife: the fork's lit top reads as a knife
    assert sorted(confused.words) == ["fork", "knife", "plate"]
    reading = read_instances(confused.rgb, expected_counts(confused), confused.camera, confused.table_size)
    assert reading.verdict == {"plate": "ok", "fork": "unsure", "knife": "unsure"} and reading.unsure
    scene = paper_scene("dining", "6dof", SEED + 3)  # a knife and a spoon, read right
    assert read_instances(scene.rgb, expected_counts(scene), scene.camera, scene.table_size).counts_agree
    vs, us = np.nonzero(scene.masks["knife"][0])
    said = []
    for dv in range(-40, 41, 6):  # a second knife on every free spot of the table
        for du in range(-40, 41, 6):
            v, u = vs + dv, us + du
            if v.min() < 0 or u.min() < 0 or v.max() >= 64 or u.max() >= 64 or (scene.ids[v, u] != -1).any():
                continue
            rgb = scene.rgb.copy()
            rgb[v, u] = scene.rgb[vs, us]
            said.append(read_instances(rgb, expected_counts(scene), scene.camera, scene.table_size).verdict["knife"])
    assert len(said) > 20 and said.count("drawn twice") >= 0.9 * len(said) and "unsure" not in said


def _slid_to_touch(a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """Mask b slid along the line between the centres until it touches a (8-connected), or None off the image."""
    (va, ua), (vb, ub) = np.nonzero(a), np.nonzero(b)
    d = np.array([va.mean() - vb.mean(), ua.mean() - ub.mean()])
    d /= np.linalg.norm(d)
    for t in np.arange(0.0, 80.0, 0.5):
        v, u = np.round(vb + t * d[0]).astype(int), np.round(ub + t * d[1]).astype(int)
        if v.min() < 0 or u.min() < 0 or v.max() >= a.shape[0] or u.max() >= a.shape[1]:
            return None
        moved = np.zeros_like(a)
        moved[v, u] = True
        if (ndimage.binary_dilation(moved, structure=np.ones((3, 3), bool)) & a).any():
            return moved
    return None


@pytest.mark.parametrize("mode", ["3dof", "6dof"])
def test_two_apples_drawn_touching_are_split_at_their_waist_but_one_drawn_large_is_unsure(mode):
    """Goals draw twin fruit touching: one blob with a waist, split there with each centre where that apple
    alone reads; one apple drawn 1.42 times as wide (the area of two) has no waist and is never read as two."""
    touching, large = [], []
    for seed in range(SEED, SEED + 40):
        if sorted(paper_words("fruit", seed)) != ["apple", "apple", "plate"]:
            continue
        scene = paper_scene("fruit", mode, seed)
        expected, one = expected_counts(scene), {"apple": (1, expected_counts(scene)["apple"][1])}
        a, b = scene.masks["apple"]
        others = (scene.ids != -1) & ~a & ~b
        moved = _slid_to_touch(a, b)
        if moved is None or (moved & others).any() or (moved & a).any():
            continue
        table = np.median(scene.rgb[scene.ids == -1], axis=0)
        rgb = scene.rgb.copy()
        rgb[b] = table
        alone_a = read_instances(rgb, one, scene.camera, scene.table_size).blobs["apple"][0].centre
        rgb[moved] = scene.rgb[b]
        reading = read_instances(rgb, expected, scene.camera, scene.table_size)
        rgb[a] = table
        alone_b = read_instances(rgb, one, scene.camera, scene.table_size).blobs["apple"][0].centre
        centres = [blob.centre for blob in reading.blobs["apple"]]
        error = None
        if reading.verdict["apple"] == "ok":
            error = min(max(np.linalg.norm(centres[i] - alone_a), np.linalg.norm(centres[1 - i] - alone_b))
                        for i in (0, 1))
        touching.append(error)
        (va, ua) = np.nonzero(a)
        warp = cv2.getRotationMatrix2D((float(ua.mean()), float(va.mean())), 0.0, 1.42)
        wide = cv2.warpAffine(a.astype(np.uint8), warp, a.shape[::-1], flags=cv2.INTER_NEAREST).astype(bool)
        if (wide & others).any():
            continue
        rgb = scene.rgb.copy()
        rgb[b] = table
        rgb[wide] = cv2.warpAffine(scene.rgb, warp, a.shape[::-1], flags=cv2.INTER_NEAREST)[wide]
        large.append(read_instances(rgb, expected, scene.camera, scene.table_size).verdict["apple"])
    split = [e for e in touching if e is not None]
    assert len(touching) >= 8 and len(split) >= 0.85 * len(touching), touching
    assert max(split) < 0.003, split  # metres: the split gives each apple its own pixels, near enough
    assert len(large) >= 8 and "ok" not in large and large.count("unsure") >= 0.8 * len(large), large


def test_the_table_the_judge_reads_is_the_table_the_engine_draws():
    scene = paper_scene("office", "6dof", SEED)
    with PhysicsWorld.from_scene(scene) as world:
        ids = world.render(scene.camera).body_ids
        table = ids == world.table
    on = sees_table(scene.camera, scene.table_size, 0.0, margin=0.0)
    room = ids == -1
    assert room.sum() > 500  # the room beyond the table is a quarter of the oblique view
    assert (on & room).sum() <= 0.01 * room.sum() and (on & table).sum() >= 0.99 * table.sum()  # edge pixels
    top_down = paper_scene("office", "3dof", SEED)
    assert sees_table(top_down.camera, top_down.table_size, 0.0, margin=0.0).all()


def test_the_judge_reads_the_table_not_the_room_beyond_it_in_the_keyboards_shade():
    """A goal that draws the room a little off its colour must not read as a second keyboard."""
    for seed in range(SEED, SEED + 4):
        scene = paper_scene("office", "6dof", seed)
        with PhysicsWorld.from_scene(scene) as world:
            frame = world.render(scene.camera)
        rgb = frame.rgb.copy()
        rgb[frame.body_ids == -1] = np.asarray(COLOURS["keyboard"]) * 0.9
        endless = read_instances(rgb, expected_counts(scene), scene.camera, (100.0, 100.0))
        assert endless.verdict["keyboard"] == "drawn twice", seed  # the premise: the room reads as a keyboard
        reading = read_instances(rgb, expected_counts(scene), scene.camera, scene.table_size)
        assert reading.counts_agree, (seed, reading.verdict)
        truth = next(object_reading(o)[0] for o in scene.objects if o.word == "keyboard")
        assert np.linalg.norm(reading.blobs["keyboard"][0].centre - truth) < 0.035, seed


def test_wilson_interval_matches_the_closed_form():
    lo, hi = paper.wilson(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    assert np.isnan(paper.wilson(0, 0)[0])
    for k, n in ((0, 7), (3, 7), (7, 7), (41, 150)):
        ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        assert paper.wilson(k, n) == pytest.approx((ci.low, ci.high), abs=1e-12)


def test_the_scenes_mean_is_known_no_better_than_its_smallest_scene_allows():
    """Equal counts: the mean is the pooled share and its interval the pooled one. A scene of one trial
    weighs as much as one of three, so the mean's interval is wider than the pooled trials' would be."""
    even = paper.scenes_mean([(2 / 3, 6)] * 3)
    assert even[0] == pytest.approx(2 / 3) and even[1:3] == pytest.approx(paper.wilson(12, 18))
    assert even[3] == 3
    mean, lo, hi, k = paper.scenes_mean([(1 / 3, 3), (1.0, 1), (1 / 3, 3), None])
    assert (mean, k) == (pytest.approx(5 / 9), 3)
    assert (lo, hi) == pytest.approx(paper.wilson(5 / 9 * 5.4, 5.4))  # Kish's count: 3^2 / (1/3 + 1/1 + 1/3)
    assert hi - lo > paper.wilson(3, 7)[1] - paper.wilson(3, 7)[0]
    assert paper.scenes_mean([None, None]) is None


def _pixel_of(mask: np.ndarray, camera, z: float) -> list[float]:
    """A camera-frame point at depth z seen at the mask's most central pixel."""
    vs, us = np.nonzero(mask)
    k = int(np.argmin((us - us.mean()) ** 2 + (vs - vs.mean()) ** 2))
    return [(us[k] - camera.cx) / camera.fx * z, (vs[k] - camera.cy) / camera.fy * z, z]


def test_a_plan_that_picks_and_places_on_the_right_objects_scores_them_all_and_a_swap_does_not():
    real = paper_scene("dining", "3dof", SEED)
    goal = world_scene(real.words, "3dof", SEED + 1)
    with PhysicsWorld.from_scene(real) as w:
        f, bodies = w.render(real.camera), list(w.bodies)
    with PhysicsWorld.from_scene(goal) as w:
        goal_rgb = w.render(goal.camera).rgb
    entries = []
    for k, (r, g) in enumerate(zip(real.objects, goal.objects, strict=True)):
        entries.append({"word": r.word, "instance": r.instance, "step": k + 1, "staged": False,
                        "pick": {"position": _pixel_of(f.body_ids == bodies[k], real.camera, 0.44)},
                        "place": {"position": _pixel_of(goal.masks[g.word][0], goal.camera, 0.44)}})
    s = paper.score_pair(real, f.body_ids, bodies, goal_rgb, {"objects": entries, "unmatched": []})
    assert (s["unsure"], s["right"], s["objects"], s["causes"]) == (False, 3, 3, [])
    # A swap's object, staged on a free spot and then taken on from there to its goal, is scored on both.
    spot = {"position": [0.0, 0.0, 0.44]}  # the free spot: neither a pick nor a place that is scored
    staged = [{**entries[0], "place": spot, "staged": True}, *entries[1:],
              {**entries[0], "pick": spot, "step": 4}]
    s = paper.score_pair(real, f.body_ids, bodies, goal_rgb, {"objects": staged, "unmatched": []})
    assert (s["right"], s["causes"]) == (3, [])
    s = paper.score_pair(real, f.body_ids, bodies, goal_rgb, {"objects": staged[:-1], "unmatched": []})
    assert s["right"] == 2 and s["causes"] == ["region on the wrong object"]  # left at its free spot
    entries[1]["place"], entries[2]["place"] = entries[2]["place"], entries[1]["place"]  # cutlery swapped
    s = paper.score_pair(real, f.body_ids, bodies, goal_rgb, {"objects": entries, "unmatched": []})
    assert s["right"] == 1 and s["causes"] == ["region on the wrong object"] * 2


def test_one_served_pair_gives_a_well_formed_row(monkeypatch):
    monkeypatch.setenv("PACA_MODEL", "toy")
    base = random.Random(os.getpid()).randrange(20_000, 40_000, 10)
    with paper.serve_all(base, 4, 0):
        rows = paper.matching_part(f"http://127.0.0.1:{base + 3}", 1, 4, ("3dof",), 1)
    for name in PAPER_SCENES:
        r = rows[("3dof", name)]
        assert r["pairs"] == 1 and r["unsure"] + len(r["shares"]) == 1
        assert all(0.0 <= x <= 1.0 for x in r["shares"])
        assert sum(r["causes"].values()) == r["objects"] - r["right"]
    lines = paper.tables(None, rows, None, ("3dof",))
    assert any(line.startswith("| paper: matching, PACA | 83.75%") for line in lines)
    assert any(line.startswith("| ours, toy on the physics arm, 3dof, 1 goal per plan |") for line in lines)
    whole = [line for line in lines if line.startswith("| ours, 3dof, goals read whole |")]
    assert len(whole) == 1 and whole[0].count("|") == len(PAPER_SCENES) + 3


def test_rows_over_whole_goals_count_only_the_pairs_and_trials_whose_goal_holds_every_object():
    matching = {("3dof", s): {"pairs": 2, "unsure": 0, "shares": [1.0, 1 / 3], "whole": [(3, 3)], "objects": 6,
                              "right": 4, "causes": {}} for s in PAPER_SCENES}
    execution = {("3dof", s): {"trials": 4, "unsure": 1, "whole": 2, "one": 1, "loop": 2, "one_causes": {},
                               "loop_causes": {}} for s in PAPER_SCENES}
    execution[("3dof", "fruit")].update(unsure=3, whole=1, loop=1)  # one sure trial, a success
    lines = paper.tables(None, matching, execution, ("3dof",), goals=3)
    row = {line.split(" | ")[0][2:]: line.split(" | ")[1:] for line in lines if line.startswith("| ours")}
    assert row["ours, toy on the physics arm, 3dof, best of 3 goals per plan"][-1] == \
        "66.7% [44%, 84%]; pooled 66.7% [44%, 84%] (6 pairs) |"
    assert row["ours, 3dof, goals read whole"][0].startswith("100.0% [44%, 100%] (1 pairs)")
    assert row["ours, 3dof, one pass, best of 3 goals per plan"][0].startswith("33.3% [6%, 79%] (1/3)")
    assert row["ours, 3dof, one pass, goals read whole"][0].startswith("50.0% [9%, 91%] (1/2)")
    # The mean is the scenes' mean, as the paper averages its columns; pooling weighs fruit's one trial less.
    assert row["ours, 3dof, one pass, best of 3 goals per plan"][-1] == \
        "55.6% [21%, 85%]; pooled 42.9% [16%, 75%] (3/7) |"
    assert row["ours, 3dof, within 3 looks, goals read whole"][-1] == \
        "100.0% [54%, 100%]; pooled 100.0% [57%, 100%] (5/5) |"


def test_the_judge_tells_a_table_in_place_from_one_placed_or_turned_off_its_goal():
    """3-DoF: the goal's reading against the engine's own table; a keyboard shifted 6 cm is placed off, one
    turned 60 degrees (its centre kept) is turned off: the two causes the paper's criterion counts apart."""
    goal = paper_scene("office", "3dof", SEED)
    with PhysicsWorld.from_scene(goal) as world:
        reading = read_instances(world.render(goal.camera).rgb, expected_counts(goal), goal.camera, goal.table_size)
        states = world.states()
    assert reading.counts_agree, reading.verdict
    assert reading.blobs["keyboard"][0].axis is not None  # a turn the judge reads
    keyboard = goal.find("keyboard", 0)

    def look(dx: float, dtheta: float):
        objs = list(goal.objects)
        o = objs[keyboard]
        objs[keyboard] = o.moved(o.x + dx, o.y, o.theta + dtheta)
        return paper.Look(goal.camera, objs, states)

    assert paper.judge_table(look(0.0, 0.0), reading, "3dof") == (True, None)
    assert paper.judge_table(look(0.06, 0.0), reading, "3dof") == (False, "placed off its goal")
    assert paper.judge_table(look(0.0, np.radians(60.0)), reading, "3dof") == (False, "turned off its goal")
    assert paper.judge_table(look(0.0, np.radians(60.0)), reading, "6dof") == (True, None)  # positions only


def test_tables_cut_to_the_scenes_asked_for():
    rows = {("3dof", "office"): {"pairs": 1, "unsure": 0, "shares": [1.0], "whole": [(3, 3)], "objects": 3,
                                 "right": 3, "causes": {}}}
    lines = paper.tables(None, rows, None, ("3dof",), scenes=("office",))
    assert "| row | office | mean |" in lines
    assert "| paper: matching, PACA | 87.78% | 87.78% |" in lines
