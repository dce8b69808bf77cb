"""Matching: oracle representations of synthetic scenes, known transforms recovered, bad input named."""

from __future__ import annotations

import math

import cv2
import numpy as np
import open3d as o3d
import pytest
from scipy import ndimage
from scipy.spatial.transform import Rotation

from paca.errors import InputError
from paca.matching import (
    DEPTH_MISSING,
    DEPTH_UNALIGNED,
    EMPTY_REPRESENTATION,
    NO_GOAL_INSTANCE,
    NO_REAL_INSTANCE,
    OFF_TABLE,
    PLACE_TAKEN,
    SHARED_PICK,
    WORD_NOT_IN_GOAL,
    WORD_NOT_IN_REAL,
    MatchConfig,
    MatchResult,
    ObjectMatch,
    OrderConfig,
    TablePlane,
    align_depth,
    angle_about,
    describe,
    fit_planar,
    fit_table_plane,
    match,
    quaternion_from_matrix,
    register,
    rigid_fit_2d,
    rotation_about,
    split_instances,
    split_merged,
    whole_moves,
)
from paca.matching.assign import WEIGHTS, assign
from paca.matching.spatial import MAX_FOOTPRINT_SIDE, _footprints, lift_mask_dense
from paca.matching.types import Intrinsics
from paca.rearrange import is_done
from paca.scenes import (
    COLOURS,
    PlanarMove,
    Scene,
    SceneObject,
    make_goal_pair,
    oblique_camera,
    render_scene,
    top_down_camera,
)
from paca.scenes.objects import BUILDERS, build_object
from paca.scenes.world import MARGIN_PX, world_camera, world_pair, world_table


def matched(result, word: str, instance: int):
    """The match of real instance `instance` of `word`, if any."""
    return next((m for m in result.objects if m.word == word and m.instance == instance), None)


def oracle(scene: Scene, erode: int = 3, drop: dict[str, list[int]] | None = None) -> dict[str, dict]:
    """R(w) from ground truth: region = the union of the word's masks, core = those masks eroded."""
    out = {}
    kernel = np.ones((2 * erode + 1, 2 * erode + 1), np.uint8)
    for word, masks in scene.masks.items():
        region = np.zeros(masks[0].shape, dtype=bool)
        core = np.zeros_like(region)
        for i, m in enumerate(masks):
            if drop and i in drop.get(word, []):
                continue
            region |= m
            core |= cv2.erode(m.astype(np.uint8), kernel).astype(bool)
        out[word] = {"region": region, "core": core}
    return out


def scene_instance(scene: Scene, word: str, pixel: tuple[float, float]) -> int:
    """Which of the scene's instances of `word` a matcher instance is (its centroid lies on the mask)."""
    u, v = (round(c) for c in pixel)
    hits = [i for i, m in enumerate(scene.masks[word]) if m[v, u]]
    assert len(hits) == 1, (word, pixel, hits)
    return hits[0]


def rotation_error_deg(a: np.ndarray, b: np.ndarray) -> float:
    r = a[:3, :3].T @ b[:3, :3]
    return math.degrees(math.acos(float(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))))


def wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def relative_depth(depth: np.ndarray, scale: float = 1.0, shift: float = 0.0) -> np.ndarray:
    """Affine-invariant depth like Marigold's: (d - dmin) / range, then any affine map; far for no reading."""
    valid = depth > 0
    d = depth.astype(np.float64)
    rel = (d - d[valid].min()) / np.ptp(d[valid])
    return np.where(valid, scale * rel + shift, scale + shift)


def expected_goal_pixels(real: Scene, word: str, inst: int, camera_transform: np.ndarray) -> tuple:
    """Real mask pixels and where the true move sends them, through the clean real depth."""
    cam = real.camera
    vv, uu = np.nonzero(real.masks[word][inst])
    z = real.depth_clean[vv, uu].astype(np.float64)
    pts = np.stack([(uu - cam.cx) / cam.fx * z, (vv - cam.cy) / cam.fy * z, z], axis=1)
    moved = pts @ camera_transform[:3, :3].T + camera_transform[:3, 3]
    proj = np.stack([cam.fx * moved[:, 0] / moved[:, 2] + cam.cx, cam.fy * moved[:, 1] / moved[:, 2] + cam.cy], 1)
    return np.stack([uu, vv], axis=1).astype(np.float64), proj


# --- 3-DoF -------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def dining_pair():
    cam = top_down_camera(256)
    return make_goal_pair(["plate", "fork", "knife", "spoon"], camera=cam, seed=3, min_visible=0.98)


def test_3dof_pixels_recovers_known_moves(dining_pair) -> None:
    real, goal, truth = dining_pair
    res = match(oracle(goal), oracle(real), mode="3dof")
    assert isinstance(res, MatchResult) and not res.unmatched
    assert len(res.objects) == 4
    for m in res.objects:
        assert m.units == "px"
        inst = scene_instance(real, m.word, m.pick_pixel)
        gt = truth[real.find(m.word, inst)]
        src, expected = expected_goal_pixels(real, m.word, inst, gt.camera_transform)
        got = src @ m.transform[:2, :2].T + m.transform[:2, 3]
        if m.word == "plate":  # round: only where its centre goes is defined
            got, expected = got.mean(0, keepdims=True), expected.mean(0, keepdims=True)
        err = float(np.linalg.norm(got - expected, axis=1).mean())
        assert err < 1.5, (m.word, err)
        if m.word != "plate":  # a plate is round: any turn fits it
            assert abs(math.degrees(wrap(m.delta["theta"] - gt.move.dtheta))) < 2.0, m.word
        assert m.fitness > 0.9
        np.testing.assert_allclose(m.place.position, m.transform[:3, :3] @ m.pick.position + m.transform[:3, 3])


def test_3dof_metric_with_depth(dining_pair) -> None:
    real, goal, truth = dining_pair
    res = match(oracle(goal), oracle(real), mode="3dof", real_depth=real.depth, intrinsics=real.intrinsics)
    n, d = res.table_plane
    np.testing.assert_allclose(n, real.table_plane[0], atol=1e-4)
    assert d == pytest.approx(real.table_plane[1], abs=1e-4)
    for m in res.objects:
        assert m.units == "m"
        gt = truth[real.find(m.word, scene_instance(real, m.word, m.pick_pixel))]
        # The pick point (top surface centre) goes where the true move sends it, within 5 mm.
        np.testing.assert_allclose(
            m.place.position, (gt.camera_transform @ np.append(m.pick.position, 1))[:3], atol=5e-3
        )
        if m.word != "plate":
            assert abs(math.degrees(wrap(m.delta["theta"] - gt.move.dtheta))) < 2.0
        assert abs(m.delta["z"]) < 1e-9
        # The quaternions are the grasp frame before and after the turn about the normal.
        r_pick, r_place = (Rotation.from_quat(q).as_matrix() for q in (m.pick.orientation, m.place.orientation))
        np.testing.assert_allclose(r_place, m.transform[:3, :3] @ r_pick, atol=1e-9)
        np.testing.assert_allclose(r_pick[:, 2], -n, atol=1e-9)


@pytest.mark.parametrize("mode", ["3dof", "6dof"])
def test_two_words_read_on_one_object_get_one_move(dining_pair, oblique_pair, mode) -> None:
    """A second word's attention sits on the first's object: one object, so one entry moves it, the other says why."""
    real, goal, truth = dining_pair if mode == "3dof" else oblique_pair
    words = real.words
    a, b = words[0], words[1]
    reps = oracle(real)
    reps[b] = dict(reps[a])  # b's real representation is a's object
    kwargs = dict(real_depth=real.depth, intrinsics=real.intrinsics)
    if mode == "6dof":
        kwargs |= dict(goal_depth=relative_depth(goal.depth_clean), goal_depth_kind="relative")
    res = match(oracle(goal), reps, mode=mode, **kwargs)
    movers = [m for m in res.objects if m.word in (a, b)]
    shared = [u for u in res.unmatched if u.reason == SHARED_PICK]
    assert len(movers) == 1 and len(shared) == 1, (movers, res.unmatched)
    assert {movers[0].word, shared[0].word} == {a, b} and movers[0].word in shared[0].detail
    picks = [tuple(np.round(m.pick.position, 4)) for m in res.objects]
    assert len(picks) == len(set(picks))  # no two entries of the plan pick the same point
    # the entry kept is the object's own word, and it is sent where the true move sends it
    assert movers[0].word == a
    gt = truth[real.find(a, scene_instance(real, a, movers[0].pick_pixel))]
    expected = (gt.camera_transform @ np.append(movers[0].pick.position, 1))[:3]
    np.testing.assert_allclose(movers[0].place.position, expected, atol=0.01)
    assert is_done([True], [shared[0].reason])  # an entry on another's object does not keep a task from done


def test_an_object_two_words_claim_goes_to_the_word_with_no_other_object() -> None:
    """A pen's attention covers the pen and the stapler beside it, and the goal draws two pens: the stapler
    is claimed by a pen entry that fits better than the stapler's own weak region. It goes to the stapler,
    the one word with no other object, not to the better fit (which left the stapler nothing to move)."""
    def bar(cx: int, cy: int, length: int = 16) -> np.ndarray:
        m = np.zeros((64, 64), bool)
        m[cy - 2:cy + 2, cx - length // 2:cx + length // 2] = True
        return m

    empty = np.zeros((64, 64), bool)
    goal = {"pen": {"region": bar(14, 12) | bar(14, 52), "core": empty},
            "stapler": {"region": bar(50, 52), "core": empty}}
    real = {"pen": {"region": bar(40, 20) | bar(40, 44), "core": empty},
            "stapler": {"region": bar(42, 44, length=8), "core": empty}}  # its own region: weak, short
    res = match(goal, real)
    by_word = {m.word: m for m in res.objects}
    assert sorted(by_word) == ["pen", "stapler"] and len(res.objects) == 2, (res.objects, res.unmatched)
    assert math.dist(by_word["stapler"].pick_pixel, (42, 44)) < 2
    assert math.dist(by_word["pen"].pick_pixel, (40, 20)) < 2
    (shared,) = [u for u in res.unmatched if u.reason == SHARED_PICK]
    assert shared.word == "pen" and f"stapler#{by_word['stapler'].instance}" in shared.detail
    # the better fit alone would have given the stapler to the pen entry
    alone = {w: match({w: goal[w]}, {w: {"region": bar(40, 44) if w == "pen" else real[w]["region"], "core": empty}})
             for w in goal}
    assert alone["pen"].objects[0].cost < alone["stapler"].objects[0].cost


def test_3dof_180_degree_ambiguity() -> None:
    cam = top_down_camera(256)
    moves = [PlanarMove(0.12, 0.02, math.radians(172.0)), PlanarMove(-0.05, 0.1, math.radians(178.0))]
    real, goal, truth = make_goal_pair(
        ["spoon", "keyboard"], camera=cam, seed=1, poses=[(-0.2, 0.15, 0.3), (0.05, -0.15, 0.0)], moves=moves
    )
    res = match(oracle(goal), oracle(real))
    spoon, keyboard = matched(res, "spoon", 0), matched(res, "keyboard", 0)
    # The spoon is asymmetric: the turn must not come out flipped by pi.
    assert abs(math.degrees(wrap(spoon.delta["theta"] - moves[0].dtheta))) < 2.0
    # The keyboard is a symmetric box: theta or theta - pi are both right, and the outline must overlay.
    err = min(abs(wrap(keyboard.delta["theta"] - moves[1].dtheta)), abs(wrap(keyboard.delta["theta"])))
    assert math.degrees(err) < 2.0
    vv, uu = np.nonzero(real.masks["keyboard"][0])
    moved = np.stack([uu, vv], 1) @ keyboard.transform[:2, :2].T + keyboard.transform[:2, 3]
    mi = np.clip(np.rint(moved).astype(int), 0, 255)
    assert goal.masks["keyboard"][0][mi[:, 1], mi[:, 0]].mean() > 0.97
    assert truth[1].move.dtheta == pytest.approx(moves[1].dtheta)


# apple, orange, plate: apart from each other before and after, and in both cameras' views
ROUND_POSES = [(-0.16, -0.16, 0.4), (0.16, -0.16, 1.0), (-0.16, 0.14, -2.0)]
ROUND_MOVES = [PlanarMove(0.12, 0.04, math.radians(70.0)), PlanarMove(0.02, 0.12, math.radians(-130.0)),
               PlanarMove(0.3, 0.0, math.radians(35.0))]


def _bar(angle_deg: float, knob: int, size: int = 96) -> np.ndarray:
    """A 50 x 12 px bar turned by angle_deg about the image centre, with a round knob of radius `knob` on one end."""
    m = np.zeros((size, size), np.uint8)
    cv2.fillPoly(m, [cv2.boxPoints(((48, 48), (50, 12), angle_deg)).astype(np.int32)], 1)
    if knob:
        a = math.radians(angle_deg)
        cv2.circle(m, (round(48 + 22 * math.cos(a)), round(48 + 22 * math.sin(a))), knob, 1, -1)
    return m.astype(bool)


@pytest.mark.parametrize(("knob", "share", "turn_deg"),
                         [(0, 0.0, 10), (0, 0.1, 10), (7, 0.0, -170), (7, 0.1, -170), (7, 0.3, 10), (10, 0.3, -170)])
def test_twin_share_asks_the_smaller_of_two_turns_that_fit_alike(knob, share, turn_deg) -> None:
    """The goal bar is the real one turned by 190 degrees. A bare bar fits the 10-degree twin as well, and
    that smaller turn is asked; a small knob on one end fits 18% better at -170 degrees, which twin_share
    0.1 believes and 0.3 does not; a large knob is believed at 0.3."""
    empty = np.zeros((96, 96), bool)
    fit = fit_planar(describe("x", 0, _bar(0, knob), empty), describe("x", 0, _bar(190, knob), empty),
                     twin_share=share)
    assert abs(math.degrees(wrap(fit.theta - math.radians(turn_deg)))) < 1.5, math.degrees(fit.theta)


@pytest.mark.parametrize("mode", ["3dof", "6dof"])
def test_round_objects_get_no_turn(mode) -> None:
    """An apple's or a plate's outline fits any turn: the plan shifts it and reports theta 0, so "in place" can hold."""
    cam = world_camera(mode)  # 64 px, where the toy model's plans are judged
    real, goal, truth = make_goal_pair(["apple", "orange", "plate"], camera=cam, seed=4, poses=ROUND_POSES,
                                       moves=ROUND_MOVES, noise=mode == "6dof")
    kwargs = {} if mode == "3dof" else dict(real_depth=real.depth, goal_depth=relative_depth(goal.depth_clean),
                                            intrinsics=real.intrinsics)
    res = match(oracle(goal), oracle(real), mode=mode, **kwargs)
    assert not res.unmatched and len(res.objects) == 3
    for m in res.objects:
        assert m.delta["theta"] == 0.0, m.word
        gt = truth[real.find(m.word, 0)]
        if mode == "3dof":
            moved = m.transform[:2, :2] @ np.asarray(m.pick_pixel) + m.transform[:2, 3]
            vv, uu = np.nonzero(goal.masks[m.word][0])  # perspective shows other sides: the goal's own centre
            assert np.linalg.norm(moved - [uu.mean(), vv.mean()]) < 0.5, m.word
        else:
            obj = real.objects[real.find(m.word, 0)]
            centre = real.poses[m.word][0].camera_from_object @ np.array([0.0, 0.0, obj.top / 2, 1.0])
            err = np.linalg.norm((m.transform @ centre)[:3] - (gt.camera_transform @ centre)[:3])
            assert err < 0.02, (m.word, err)


@pytest.mark.parametrize(("word", "size", "turn_deg"), [("mug", 256, 100.0), ("book", 64, 12.0), ("book", 64, -25.0)])
def test_shapes_that_show_a_turn_keep_it(word, size, turn_deg) -> None:
    """A mug's handle, a book's corners: a turn that fits clearly better than none is kept, even at 64 px."""
    cam = top_down_camera(size, height=0.35 if word == "mug" else 0.45)
    moves = [PlanarMove(0.08, 0.04, math.radians(turn_deg))]
    real, goal, _ = make_goal_pair([word], camera=cam, seed=2, poses=[(-0.05, -0.03, 0.2)], moves=moves)
    m = matched(match(oracle(goal, erode=3 if size > 64 else 1), oracle(real, erode=3 if size > 64 else 1)), word, 0)
    err = abs(math.degrees(wrap(m.delta["theta"] - moves[0].dtheta)))
    if word == "book":
        err = min(err, 180.0 - err)  # a box: a half turn fits as well
    assert err < 5.0, m.delta


def test_two_apples_assigned_by_shape_not_travel() -> None:
    cam = top_down_camera(256)
    # Apples swap places (plus a shift): pairing by travel distance would cross them over.
    real, goal, truth = make_goal_pair(
        ["apple", "apple"],
        camera=cam,
        seed=0,
        size_jitter=0.15,
        poses=[(-0.12, 0.0, 0.0), (0.12, 0.0, 0.0)],
        moves=[PlanarMove(0.21, 0.06, 0.5), PlanarMove(-0.21, -0.06, -0.3)],
    )
    scales = [o.extra["scale"] for o in real.objects]
    assert abs(scales[0] - scales[1]) > 0.08
    res = match(oracle(goal), oracle(real))
    assert len(res.objects) == 2 and not res.unmatched
    for m in res.objects:
        inst = scene_instance(real, "apple", m.pick_pixel)
        goal_inst = scene_instance(goal, "apple", m.place_pixel)
        assert inst == goal_inst
        gt = truth[inst]
        src, expected = expected_goal_pixels(real, "apple", inst, gt.camera_transform)
        got = src @ m.transform[:2, :2].T + m.transform[:2, 3]
        # 6 cm tall apples show more or less side wall depending on where they stand: a pixel-space
        # rigid model is off by up to a few pixels for tall objects (flat ones: see above, < 1.5 px).
        assert np.linalg.norm(got.mean(0) - expected.mean(0)) < 3.0


def test_three_real_apples_two_goal() -> None:
    cam = top_down_camera(256)
    real, goal, _ = make_goal_pair(["apple", "apple", "apple", "plate"], camera=cam, seed=4, size_jitter=0.15)
    res = match(oracle(goal, drop={"apple": [1]}), oracle(real))
    apples = [m for m in res.objects if m.word == "apple"]
    assert len(apples) == 2
    lone = [u for u in res.unmatched if u.word == "apple"]
    assert len(lone) == 1 and lone[0].reason == NO_GOAL_INSTANCE and lone[0].side == "real"
    # The real apple left over is the one whose goal was removed (sizes differ by seed).
    assert all(
        scene_instance(real, "apple", m.pick_pixel) == scene_instance(goal, "apple", m.place_pixel) for m in apples
    )
    # And the other way round: two real, three goal.
    res = match(oracle(goal), oracle(real, drop={"apple": [0]}))
    assert [u.reason for u in res.unmatched] == [NO_REAL_INSTANCE]


def test_an_object_in_place_keeps_its_goal_instance() -> None:
    """The goal shows two oranges for one: the real orange standing on one of them stays paired with it,
    though the other is closer in size (shape alone would send it across the table)."""
    cam = top_down_camera(256)
    real = render_scene([_scene_object("orange", 0, 1.0, -0.15, 0.1, 0.0)], cam)
    goal = render_scene([_scene_object("orange", 0, 1.0, 0.15, -0.1, 0.0),  # the real one's size, elsewhere
                         _scene_object("orange", 1, 1.2, -0.15, 0.1, 0.0)], cam)  # bigger, where the real one is
    res = match(oracle(goal), oracle(real))
    (m,) = res.objects
    assert goal.masks["orange"][1][round(m.place_pixel[1]), round(m.place_pixel[0])]  # the bigger one, in place
    assert math.hypot(m.delta["x"], m.delta["y"]) < 3.0
    assert [u.reason for u in res.unmatched] == [NO_REAL_INSTANCE]


def test_unmatched_reasons_for_missing_and_empty_words() -> None:
    cam = top_down_camera(128)
    real, goal, _ = make_goal_pair(["apple", "orange", "plate"], camera=cam, seed=2)
    g, r = oracle(goal), oracle(real)
    del g["orange"]
    r["banana"] = {"region": np.zeros((128, 128), bool), "core": np.zeros((128, 128), bool)}
    g["banana"] = dict(r["banana"])
    g["banana"]["region"] = g["banana"]["region"].copy()
    g["banana"]["region"][60:70, 60:70] = True
    g["cup"] = {"region": np.zeros((128, 128), bool), "core": None}
    g["cup"]["region"][5:7, 5:7] = True  # a 4 px speck: below min_area
    res = match(g, r)
    reasons = {(u.word, u.side, u.reason) for u in res.unmatched}
    assert ("orange", "real", WORD_NOT_IN_GOAL) in reasons
    assert ("banana", "real", EMPTY_REPRESENTATION) in reasons
    assert ("banana", "goal", NO_REAL_INSTANCE) in reasons
    assert not any(u.word == "cup" for u in res.unmatched)  # specks are not instances
    assert {m.word for m in res.objects} == {"apple", "plate"}
    g2 = {"pear": {"region": g["banana"]["region"], "core": None}}
    res = match(g2, {})
    assert [(u.word, u.reason) for u in res.unmatched] == [("pear", WORD_NOT_IN_REAL)]
    assert res.to_dict()["unmatched"][0]["reason"] == WORD_NOT_IN_REAL


def test_split_instances_drops_specks() -> None:
    region = np.zeros((64, 64), bool)
    region[5:15, 5:15] = True
    region[40:50, 30:45] = True
    region[60, 60] = True
    core = np.zeros_like(region)
    core[8:12, 8:12] = True
    insts = split_instances("apple", region, core, min_area=20)
    assert [i.area for i in insts] == [100, 150]
    assert insts[0].core.sum() == 16 and insts[1].core.sum() == 0
    np.testing.assert_allclose(insts[1].centroid, [37.0, 44.5])
    assert math.degrees(abs(insts[1].angle)) < 1e-6


# --- 6-DoF -------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def oblique_pair():
    # Within the D405's working range (0.07-0.5 m ideal), no object hiding another.
    cam = oblique_camera(256, tilt_deg=40, distance=0.45)
    return make_goal_pair(["fork", "spoon", "book", "mug", "apple"], camera=cam, seed=8, noise=True, min_visible=0.98)


def test_6dof_recovers_3d_transforms(oblique_pair) -> None:
    real, goal, truth = oblique_pair
    goal_rel = relative_depth(goal.depth_clean, scale=1.0, shift=0.0)
    res = match(
        oracle(goal), oracle(real), mode="6dof", real_depth=real.depth, goal_depth=goal_rel, intrinsics=real.intrinsics
    )
    al = res.depth_alignment
    valid = goal.depth_clean > 0
    true_scale = float(np.ptp(goal.depth_clean[valid]))
    assert al.scale == pytest.approx(true_scale, rel=0.01)
    assert al.shift == pytest.approx(float(goal.depth_clean[valid].min()), abs=2e-3)
    assert al.inliers > 0.8 * al.total
    assert not res.unmatched and len(res.objects) == 5
    for m in res.objects:
        inst = scene_instance(real, m.word, m.pick_pixel)
        obj = real.objects[real.find(m.word, inst)]
        gt = truth[real.find(m.word, inst)]
        centre = real.poses[m.word][inst].camera_from_object @ np.array([0.0, 0.0, obj.top / 2, 1.0])
        err = np.linalg.norm((m.transform @ centre)[:3] - (gt.camera_transform @ centre)[:3])
        assert err < 0.01, (m.word, err)
        rot_err = rotation_error_deg(m.transform, gt.camera_transform)
        if m.word == "book":  # a box: its spine is 1 mm proud, so a half turn fits as well
            rot_err = min(rot_err, 180.0 - rot_err)
        if m.word not in ("apple", "mug"):  # round; a mug's handle may face away from the camera
            assert rot_err < 3.0, (m.word, rot_err)
        # Only a turn about the table normal: the normal is its axis.
        n = res.table_plane[0]
        np.testing.assert_allclose(m.transform[:3, :3] @ n, n, atol=1e-9)
        assert m.fitness > 0.5 and m.rmse < 0.008


def _place_error(res: MatchResult, real: Scene, truth: list, word: str) -> float:
    """How far the match of `word` sends the object's mid-height centre from where the true move does (m)."""
    (m,) = [m for m in res.objects if m.word == word]
    inst = scene_instance(real, m.word, m.pick_pixel)
    obj, gt = real.objects[real.find(m.word, inst)], truth[real.find(m.word, inst)]
    centre = real.poses[m.word][inst].camera_from_object @ np.array([0.0, 0.0, obj.top / 2, 1.0])
    return float(np.linalg.norm((m.transform @ centre)[:3] - (gt.camera_transform @ centre)[:3]))


def test_6dof_a_goal_drawn_too_near_the_camera_stands_as_tall_as_the_real(oblique_pair) -> None:
    """A goal depth that draws the mug 7% too near along its rays (the toy depth model drew its top 1 to
    4 cm high): an upright object keeps its height, so the goal is slid back along its rays to stand as
    tall as the real mug and placed where the true move sends it, not 3.7 cm short towards the camera."""
    real, goal, truth = oblique_pair
    depth = goal.depth_clean.astype(np.float64)
    depth[goal.masks["mug"][0]] *= 0.93
    errors = {}
    for limit in (MatchConfig().max_stand_rescale, 0.0):
        res = match(oracle(goal), oracle(real), mode="6dof", real_depth=real.depth, goal_depth=depth,
                    intrinsics=real.intrinsics, config=MatchConfig(max_stand_rescale=limit))
        errors[limit] = _place_error(res, real, truth, "mug")
    assert errors[MatchConfig().max_stand_rescale] < 0.01 and errors[0.0] > 0.03, errors


def test_6dof_a_goal_region_that_takes_in_a_neighbour_is_placed_on_its_object(oblique_pair) -> None:
    """The goal fork's region runs on into a piece of the mug beside it (a bridge of two pixels): goal
    points over 1.5 times the real fork's height, and 2 cm over it, are the mug's, and are left out of its
    fit, so it is placed within a centimetre; fitted with them, it was sent 8 cm off (17 cm with the
    goal slid to the mug's height)."""
    real, goal, truth = oblique_pair
    fork, mug = goal.masks["fork"][0], goal.masks["mug"][0]
    piece = mug & ndimage.binary_dilation(fork, iterations=10)
    (fv, fu), (pv, pu) = np.nonzero(fork), np.nonzero(piece)
    i, j = np.unravel_index(((fv[:, None] - pv) ** 2 + (fu[:, None] - pu) ** 2).argmin(), (len(fv), len(pv)))
    bridge = cv2.line(np.zeros(fork.shape, np.uint8), (int(fu[i]), int(fv[i])), (int(pu[j]), int(pv[j])), 1, 2)
    rep = oracle(goal)
    rep["fork"]["region"] = fork | piece | bridge.astype(bool)
    assert ndimage.label(rep["fork"]["region"], structure=np.ones((3, 3)))[1] == 1 and piece.sum() > 100
    errors = []
    for cfg in (MatchConfig(), MatchConfig(neighbour_rise=math.inf, neighbour_margin_m=math.inf)):
        res = match(rep, oracle(real), mode="6dof", real_depth=real.depth, goal_depth=goal.depth_clean,
                    intrinsics=real.intrinsics, config=cfg)
        errors.append(_place_error(res, real, truth, "fork"))
    assert errors[0] < 0.01 and errors[1] > 0.05, errors


@pytest.mark.parametrize("bad", ["inverted", "other view"])
def test_6dof_goal_depth_from_another_view_gives_no_poses(oblique_pair, bad) -> None:
    """A goal whose table does not recede like the real one (a top-down-looking goal, say): valid input,
    no usable geometry, so every real object is unmatched with the reason, instead of poses metres off."""
    real, goal, _ = oblique_pair
    rel = relative_depth(goal.depth_clean)
    if bad == "inverted":
        goal_depth, expect = 1.0 - rel, "scale"
    else:
        ripple = 0.3 * np.sin(np.arange(256) / 3.0)[None, :]  # no affine map of this is the real table
        goal_depth, expect = rel + ripple, "not seen from the real camera"
    res = match(oracle(goal), oracle(real), mode="6dof", real_depth=real.depth, goal_depth=goal_depth,
                intrinsics=real.intrinsics)
    assert not res.objects and res.depth_alignment is not None
    assert {u.word for u in res.unmatched} == set(real.words)
    assert all(u.reason == DEPTH_UNALIGNED and expect in u.detail and u.side == "real" for u in res.unmatched)


def test_footprint_raster_stays_bounded() -> None:
    """Points metres apart (a goal depth scaled wrong) get coarser cells, not a raster of gigabytes."""
    plane = TablePlane(np.array([0.0, 0.0, -1.0]), 0.5, 100)
    cloud = np.array([[0.0, 0.0, 0.5], [30.0, 20.0, 0.5]])
    (mask,), _, cell = _footprints([cloud], plane, 0.0015)
    assert max(mask.shape) <= 1.01 * MAX_FOOTPRINT_SIDE and cell > 0.01 and mask.sum() >= 2


def test_a_long_focal_length_still_lifts_a_mask_and_picks() -> None:
    """The lifting stride grows with the focal length; at fx 5e5 px it passed every pixel of the mask (whose
    bounding box's first pixel had no reading), the pick's footprint got no points and crashed (a 500)."""
    mask = np.zeros((64, 64), bool)
    mask[10:40, 10:40] = True
    depth = np.full((64, 64), 0.8)
    depth[10, 10] = 0.0
    assert len(lift_mask_dense(mask, depth, Intrinsics(5e5, 5e5, 32.0, 32.0), 0.0015)) > 0
    res = match({"apple": {"region": mask}}, {"apple": {"region": mask}}, mode="3dof", real_depth=depth,
                intrinsics=(5e5, 5e5, 32.0, 32.0))
    assert [m.word for m in res.objects] == ["apple"] and res.unmatched == []


def test_table_depth_on_one_line_is_refused_naming_real_depth() -> None:
    """Table readings on one image row span no plane: RANSAC found none and indexing its empty result was a 500."""
    mask = np.zeros((32, 32), bool)
    mask[10:20, 10:20] = True
    depth = np.zeros((32, 32))
    depth[10:20, 10:20], depth[2, :] = 0.7, 0.8
    with pytest.raises(InputError) as err:
        match({"apple": {"region": mask}}, {"apple": {"region": mask}}, mode="3dof", real_depth=depth,
              intrinsics=(30.0, 30.0, 16.0, 16.0))
    assert err.value.field == "real.depth" and "span no plane" in err.value.message


def test_6dof_matches_a_pen_smaller_than_the_depth_minimum() -> None:
    """A pen 21 pixels in a 64 px frame has fewer depth pixels than `min_depth_points` (30), all of them valid:
    half its pixels suffice, and its move is recovered to a centimetre."""
    real, goal, truth = make_goal_pair(["pen", "book"], camera=world_camera("6dof"), seed=2, margin_px=MARGIN_PX,
                                       table_size=world_table("6dof"), min_visible=0.98)
    assert int(real.masks["pen"][0].sum()) < MatchConfig().min_depth_points
    res = match(oracle(goal, erode=1), oracle(real, erode=1), mode="6dof", real_depth=real.depth,
                goal_depth=relative_depth(goal.depth_clean), intrinsics=real.intrinsics)
    assert res.unmatched == []
    (pen,) = [m for m in res.objects if m.word == "pen"]
    gt = next(t for t in truth if t.word == "pen")
    p = np.r_[np.asarray(pen.pick.position), 1.0]
    assert np.linalg.norm((pen.transform @ p)[:3] - (gt.camera_transform @ p)[:3]) < 0.012


def _moved(rep: dict, rows: int, cols: int = 0) -> dict:
    """The representation shifted in the image (the goal drew the object elsewhere)."""
    return {k: np.roll(v, (rows, cols), axis=(0, 1)) for k, v in rep.items()}


def test_6dof_goal_beyond_the_table_edge_is_off_table() -> None:
    """A goal apple drawn where the oblique real view sees past the table (no depth) gets no place pose;
    the book, on the table in both, still gets its move."""
    real, goal, _ = make_goal_pair(["apple", "book"], camera=world_camera("6dof"), seed=2, margin_px=MARGIN_PX,
                                   table_size=world_table("6dof"), min_visible=0.98)
    g = oracle(goal, erode=1)
    rows = np.nonzero(g["apple"]["region"].any(axis=1))[0]
    beyond = int(np.nonzero((real.depth > 0).any(axis=1))[0][0])  # the first row that shows the table
    assert beyond > rows.max() - rows.min() + 1
    g["apple"] = _moved(g["apple"], -int(rows.min()))  # now entirely in the rows beyond the far edge
    res = match(g, oracle(real, erode=1), mode="6dof", real_depth=real.depth,
                goal_depth=relative_depth(goal.depth_clean), intrinsics=real.intrinsics)
    assert [(u.word, u.side, u.reason) for u in res.unmatched] == [("apple", "real", OFF_TABLE)]
    assert "100%" in res.unmatched[0].detail
    assert [m.word for m in res.objects] == ["book"]


def test_6dof_goal_at_the_far_edge_whose_top_shows_past_it_is_on_the_table() -> None:
    """Seen obliquely, an orange standing at the table's far edge shows over half its pixels past the
    edge. Its footprint, from its depth, is on the table: it gets its place."""
    real, goal = world_pair(["apple", "orange"], "6dof", seed=2**31 + 38)
    (orange,) = goal.masks["orange"]
    assert (real.depth[orange] > 0).mean() < 0.5
    res = match(oracle(goal, erode=1), oracle(real, erode=1), mode="6dof", real_depth=real.depth,
                goal_depth=relative_depth(goal.depth_clean), intrinsics=real.intrinsics)
    assert res.unmatched == [] and sorted(m.word for m in res.objects) == ["apple", "orange"]


def test_a_region_that_bleeds_past_the_far_edge_keeps_its_pick_on_the_object() -> None:
    """A pen at the table's far edge, its region spilling 20 rows into the void past it (no depth there, as
    where a sensor drops the rim of a top): the pick stays on the pen, not 6 cm out over the edge."""
    cam, size = world_camera("6dof", 256), world_table("6dof")

    def pen(x: float, y: float) -> SceneObject:
        return build_object("pen", 0, np.random.default_rng(0), size_jitter=0.0, x=x, y=y, theta=0.1)

    real = render_scene([pen(0.05, size[1] / 2 - 0.02)], cam, table_size=size)
    goal = render_scene([pen(0.0, 0.0)], cam, table_size=size)
    kwargs = dict(mode="6dof", real_depth=real.depth, goal_depth=relative_depth(goal.depth_clean),
                  intrinsics=real.intrinsics)
    clean = oracle(real, erode=1)
    bled = oracle(real, erode=1)
    up = np.zeros((25, 1), np.uint8)
    up[1:21] = 1  # each pixel takes the region of the 20 rows below it: the region grows away from the camera
    bled["pen"]["region"] = cv2.dilate(clean["pen"]["region"].astype(np.uint8), up, anchor=(0, 0)).astype(bool)
    spill = bled["pen"]["region"] & ~clean["pen"]["region"]
    assert (real.depth[spill] == 0).mean() > 0.6  # most of it past the edge
    picks = []
    for rep in (clean, bled):
        (m,) = match(oracle(goal, erode=1), rep, **kwargs).objects
        picks.append((real.camera.table_from_camera @ np.append(m.pick.position, 1.0))[:2])
    assert np.linalg.norm(picks[1] - picks[0]) < 0.025  # 6.5 cm when the void was cast as the pen's far rim
    assert abs(picks[0][1] - real.objects[0].y) < 0.01


def test_3dof_goal_over_a_drop_is_off_table_and_does_not_take_the_pairing(dining_pair) -> None:
    """With metric depth, a goal instance over a drop (the floor 0.5 m below) is no place: the real plate
    pairs with the goal plate on the table; the one over the drop is an extra goal instance, not its goal."""
    real, goal, _ = dining_pair
    g, r = oracle(goal), oracle(real)
    plate = g["plate"]["region"]
    rows, cols = np.nonzero(plate)
    depth = real.depth.copy()
    # A second goal plate, moved right: the real view shows the floor there.
    shift = int(cols.max() - cols.min()) + 4
    second = _moved(g["plate"], 0, shift)
    assert not (second["region"] & plate).any() and not (second["region"] & r["plate"]["region"]).any()
    depth[second["region"]] += 0.5
    g["plate"] = {k: g["plate"][k] | second[k] for k in ("region", "core")}
    res = match(g, r, mode="3dof", real_depth=depth, intrinsics=real.intrinsics)
    assert [(u.word, u.side, u.reason) for u in res.unmatched] == [("plate", "goal", NO_REAL_INSTANCE)]
    (m,) = [m for m in res.objects if m.word == "plate"]
    assert np.hypot(*(np.array(m.place_pixel) - [cols.mean(), rows.mean()])) < 1.0
    # Without the plate on the table, the real plate has nowhere to go; it stays, and the fork, whose goal lies
    # 78% on the real plate, would come down on its rim. Allowed no shift, its place is taken
    # (paca.matching.order); allowed the tolerance, it goes as far onto the plate as it lies within it.
    g["plate"] = second
    rigid = MatchConfig(order=OrderConfig(nudge_of_tolerance=0.0))
    res = match(g, r, mode="3dof", real_depth=depth, intrinsics=real.intrinsics, config=rigid)
    assert [(u.word, u.side, u.reason) for u in res.unmatched] == [("plate", "real", OFF_TABLE),
                                                                  ("fork", "real", PLACE_TAKEN)]
    assert {m.word for m in res.objects} == {"knife", "spoon"}
    unshifted = match(g, r, mode="3dof", real_depth=depth, intrinsics=real.intrinsics,
                      config=MatchConfig(order=OrderConfig(nudge_of_tolerance=0.0, clash_share=1.0)))
    res = match(g, r, mode="3dof", real_depth=depth, intrinsics=real.intrinsics)
    assert [(u.word, u.side, u.reason) for u in res.unmatched] == [("plate", "real", OFF_TABLE)]
    (fork,) = [m for m in res.objects if m.word == "fork"]
    (goal_fork,) = [m for m in unshifted.objects if m.word == "fork"]
    shift = np.subtract(fork.place.position, goal_fork.place.position)
    assert 0.003 <= np.linalg.norm(shift) <= 0.02 and fork.delta["theta"] == goal_fork.delta["theta"]
    plate_xy = real.camera.camera_from_table @ np.array([real.objects[0].x, real.objects[0].y, 0.0, 1.0])
    assert real.objects[0].word == "plate"
    before = np.linalg.norm(np.subtract(goal_fork.place.position, plate_xy[:3])[:2])
    after = np.linalg.norm(np.subtract(fork.place.position, plate_xy[:3])[:2])
    assert after < before  # onto the plate, not off its rim into the knife's way


def test_6dof_depth_missing_and_affine_goal(oblique_pair) -> None:
    real, goal, _ = oblique_pair
    depth = real.depth.copy()
    depth[real.masks["mug"][0]] = 0.0
    goal_rel = relative_depth(goal.depth_clean, scale=2.5, shift=-0.7)
    reps_g, reps_r = oracle(goal), oracle(real)
    reps_g = {w: reps_g[w] for w in ("mug", "book")}
    reps_r = {w: reps_r[w] for w in ("mug", "book")}
    res = match(reps_g, reps_r, mode="6dof", real_depth=depth, goal_depth=goal_rel, intrinsics=real.intrinsics)
    assert [(u.word, u.reason) for u in res.unmatched] == [("mug", DEPTH_MISSING)]
    assert [m.word for m in res.objects] == ["book"]
    valid = goal.depth_clean > 0
    assert res.depth_alignment.scale == pytest.approx(float(np.ptp(goal.depth_clean[valid])) / 2.5, rel=0.01)


# --- bad input ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small():
    real, goal, _ = make_goal_pair(["apple", "plate"], camera=oblique_camera(96, tilt_deg=40), seed=0)
    return real, goal


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda g, r, kw: g["apple"].update(region=np.zeros((50, 50), bool)), "goal.objects.apple.region"),
        (lambda g, r, kw: r["apple"].update(core=np.zeros((96, 97), bool)), "real.objects.apple.core"),
        (lambda g, r, kw: r["plate"].pop("region"), "real.objects.plate.region"),
        (lambda g, r, kw: kw.update(real_depth=np.full((96, 96), np.nan)), "real.depth"),
        (lambda g, r, kw: kw.update(real_depth=np.zeros((96, 96))), "real.depth"),
        (lambda g, r, kw: kw.update(real_depth=np.ones((96, 95))), "real.depth"),
        (lambda g, r, kw: kw.update(goal_depth=None), "goal.depth"),
        (lambda g, r, kw: kw.update(goal_depth=np.full((96, 96), 0.3)), "goal.depth"),
        (lambda g, r, kw: kw.update(intrinsics=(0.0, 80.0, 48.0, 48.0)), "intrinsics.fx"),
        (lambda g, r, kw: kw.update(intrinsics={"fx": 80.0, "fy": -1.0, "cx": 48.0, "cy": 48.0}), "intrinsics.fy"),
        (lambda g, r, kw: kw.update(intrinsics=(5e-324, 80.0, 48.0, 48.0)), "intrinsics.fx"),  # overflowed
        (lambda g, r, kw: kw.update(intrinsics=(80.0, 80.0, 48.0, -1e308)), "intrinsics.cy"),
        (lambda g, r, kw: kw.update(intrinsics=None), "intrinsics"),
        (lambda g, r, kw: kw.update(mode="4dof"), "mode"),
        (lambda g, r, kw: (g.clear(), r.clear()), "real.objects"),
    ],
)
def test_bad_input_names_the_field(small, mutate, field) -> None:
    real, goal = small
    g, r = oracle(goal), oracle(real)
    g = {w: dict(v) for w, v in g.items()}
    r = {w: dict(v) for w, v in r.items()}
    kw = {
        "mode": "6dof",
        "real_depth": real.depth,
        "goal_depth": relative_depth(goal.depth_clean),
        "intrinsics": real.intrinsics,
    }
    mutate(g, r, kw)
    with pytest.raises(InputError) as exc:
        match(g, r, **kw)
    assert exc.value.field == field


def test_good_small_input_runs(small) -> None:
    real, goal = small
    res = match(
        oracle(goal),
        oracle(real),
        mode="6dof",
        real_depth=real.depth,
        goal_depth=relative_depth(goal.depth_clean),
        intrinsics=real.intrinsics,
    )
    assert {m.word for m in res.objects} == {"apple", "plate"}
    assert all(isinstance(m, ObjectMatch) for m in res.objects)
    d = res.to_dict()
    assert set(d["objects"][0]["delta"]) == {"x", "y", "z", "theta"}
    assert len(d["objects"][0]["pick"]["orientation"]) == 4


# --- small geometry units, Open3D-test style ---------------------------------------------------------------


def _tiny_cloud() -> np.ndarray:
    # An L-shaped, non-symmetric patch of points 2 mm apart on a plane z = 0.5, plus a raised ridge.
    xs, ys = np.meshgrid(np.arange(0.0, 0.06, 0.002), np.arange(0.0, 0.02, 0.002))
    base = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, 0.5)], 1)
    arm = base[:, [1, 0, 2]] + [0.0, 0.02, 0.0]
    ridge = base[base[:, 1] < 0.004] + [0.0, 0.0, -0.01]
    return np.concatenate([base, arm, ridge])


def test_register_tiny_cloud_known_transform() -> None:
    src = _tiny_cloud()
    n = np.array([0.0, 0.0, -1.0])  # table normal towards a camera at the origin, table at z = 0.52
    t = np.eye(4)
    t[:3, :3] = rotation_about(n, 0.35)
    t[:3, 3] = [0.01, -0.008, 0.0]
    dst = src @ t[:3, :3].T + t[:3, 3]
    fit = register(src, dst, TablePlane(n, 0.52, 0), voxel=0.0)
    np.testing.assert_allclose(fit.transform, t, atol=1e-6)
    assert fit.theta == pytest.approx(0.35, abs=1e-6)
    assert fit.fitness == pytest.approx(1.0) and fit.rmse < 1e-6


def test_open3d_icp_agrees_on_tiny_cloud() -> None:
    src = np.random.default_rng(3).uniform([-0.03, -0.02, 0.48], [0.05, 0.02, 0.5], size=(300, 3))
    t = np.eye(4)
    t[:3, :3] = rotation_about(np.array([0.0, 0.0, 1.0]), 0.05)
    t[:3, 3] = [0.002, 0.001, 0.0]
    a = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src))
    b = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src @ t[:3, :3].T + t[:3, 3]))
    res = o3d.pipelines.registration.registration_icp(
        a,
        b,
        0.01,
        np.eye(4),
        o3d.pipelines.registration.TransformationEstimationPointToPoint(),
        o3d.pipelines.registration.ICPConvergenceCriteria(1e-9, 1e-9, 200),
    )
    np.testing.assert_allclose(np.asarray(res.transformation), t, atol=1e-6)


def test_angle_about_projects_rotation_on_axis() -> None:
    n = np.array([0.0, -0.6, 0.8])
    r = rotation_about(n, 0.7)
    assert angle_about(r, n) == pytest.approx(0.7)
    tilt = rotation_about(np.array([1.0, 0.0, 0.0]), 0.02)
    assert angle_about(tilt @ r, n) == pytest.approx(0.7, abs=0.02)


def test_quaternion_round_trip() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        axis = rng.normal(size=3)
        r = rotation_about(axis / np.linalg.norm(axis), float(rng.uniform(-np.pi, np.pi)))
        q = quaternion_from_matrix(r)
        assert q[3] >= 0 and np.linalg.norm(q) == pytest.approx(1.0)
        np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), r, atol=1e-12)
    np.testing.assert_allclose(quaternion_from_matrix(np.eye(3)), [0, 0, 0, 1])
    half = math.sqrt(0.5)  # a quarter turn about z, and about -x written as a turn of -pi/2
    np.testing.assert_allclose(quaternion_from_matrix(rotation_about(np.array([0.0, 0.0, 1.0]), math.pi / 2)),
                               [0, 0, half, half], atol=1e-12)
    np.testing.assert_allclose(rotation_about(np.array([1.0, 0.0, 0.0]), -math.pi / 2),
                               [[1, 0, 0], [0, 0, 1], [0, -1, 0]], atol=1e-12)


def test_rigid_fit_2d_exact() -> None:
    src = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 3.0]])
    c, s = math.cos(1.0), math.sin(1.0)
    r_true = np.array([[c, -s], [s, c]])
    r, t = rigid_fit_2d(src, src @ r_true.T + [3.0, -1.0])
    np.testing.assert_allclose(r, r_true, atol=1e-12)
    np.testing.assert_allclose(t, [3.0, -1.0], atol=1e-12)


def test_align_depth_rejects_outliers() -> None:
    rng = np.random.default_rng(1)
    goal = rng.uniform(0.0, 1.0, size=(60, 60))
    real = 0.3 * goal + 0.45 + rng.normal(0, 0.0005, size=goal.shape)
    real[:10] = 0.9  # clutter the mask missed
    real[10:12] = 0.0  # holes
    al = align_depth(goal, real, np.ones_like(goal, bool), threshold=0.003)
    assert al.scale == pytest.approx(0.3, abs=2e-3) and al.shift == pytest.approx(0.45, abs=1e-3)
    assert al.inliers == pytest.approx(48 * 60, rel=0.02) and al.total == 58 * 60


def test_fit_table_plane_tiny() -> None:
    rng = np.random.default_rng(2)
    xy = rng.uniform(-0.2, 0.2, size=(500, 2))
    n = np.array([0.0, -math.sin(0.6), -math.cos(0.6)])
    d = 0.55
    # Points on n . p + d = 0: p = xy in-plane coordinates along e1, e2 plus the foot -d n.
    e1 = np.array([1.0, 0.0, 0.0])
    e2 = np.cross(n, e1)
    pts = -d * n + xy[:, :1] * e1 + xy[:, 1:] * e2
    pts = np.concatenate([pts, pts[:50] + 0.05 * n])  # an object on top
    plane = fit_table_plane(pts, 0.002)
    np.testing.assert_allclose(plane.normal, n, atol=1e-9)
    assert plane.offset == pytest.approx(d, abs=1e-9) and plane.inliers == 500
    b1, b2 = plane.basis()
    np.testing.assert_allclose(b1, e1, atol=1e-9)
    np.testing.assert_allclose(b2, e2, atol=1e-9)


# --- same-word instances: metric sizes, lengths, touching objects ------------------------------------------


def _scene_object(word: str, instance: int, scale: float, x: float, y: float, theta: float) -> SceneObject:
    """An object of an exact size (build_object draws it)."""
    prims, symmetric = BUILDERS[word](COLOURS[word], scale)
    return SceneObject(word, instance, x, y, theta, tuple(prims), COLOURS[word], symmetric, {"scale": scale})


def _pixel_assignment(real: Scene, goal: Scene, word: str) -> list[tuple[int, int]]:
    """(real, goal) scene instances the image-only descriptor (no footprint) pairs."""
    rep_r, rep_g = oracle(real)[word], oracle(goal)[word]
    rs = split_instances(word, rep_r["region"], rep_r["core"])
    gs = split_instances(word, rep_g["region"], rep_g["core"])
    pairs, _, _ = assign(rs, gs, rep_r["region"].shape)
    return sorted(
        (scene_instance(real, word, tuple(rs[i].centroid)), scene_instance(goal, word, tuple(gs[j].centroid)))
        for i, j, _ in pairs
    )


def test_6dof_oblique_same_word_by_metric_size() -> None:
    # Apples 15% apart in size; seen at 45 degrees the near one looks twice as big as the far one, so
    # the small near apple has the larger image area, and in the goal they swap near and far.
    cam = oblique_camera(256, tilt_deg=45, distance=0.45)
    small_near, big_far = (-0.08, -0.1), (0.08, 0.1)
    real = render_scene(
        [_scene_object("apple", 0, 1.0, *small_near, 0.0), _scene_object("apple", 1, 1.15, *big_far, 0.0)], cam
    )
    goal = render_scene(
        [_scene_object("apple", 0, 1.0, 0.1, 0.12, 0.0), _scene_object("apple", 1, 1.15, -0.1, -0.08, 0.0)], cam
    )
    rep_r, rep_g = oracle(real), oracle(goal)
    areas = [int(m.sum()) for m in real.masks["apple"]]
    assert areas[0] > 1.3 * areas[1]  # perspective beats the size difference in the image
    assert _pixel_assignment(real, goal, "apple") == [(0, 1), (1, 0)]  # image areas swap them
    res = match(
        rep_g,
        rep_r,
        mode="6dof",
        real_depth=real.depth_clean,
        goal_depth=relative_depth(goal.depth_clean, 2.0, 0.3),
        intrinsics=real.intrinsics,
    )
    moves = whole_moves(res.objects)  # they swap places: one goes through a free spot
    assert len(moves) == 2 and not res.unmatched
    for m in moves:
        assert scene_instance(real, "apple", m.pick_pixel) == scene_instance(goal, "apple", m.place_pixel)


def test_3dof_two_pens_by_length(monkeypatch) -> None:
    # Pens 15% apart in length, both 1 cm wide (4 px): their areas are swamped by pixel rounding of the
    # width, their lengths are not. They swap places in the goal.
    cam = top_down_camera(256)
    real = render_scene(
        [_scene_object("pen", 0, 1.0, -0.12, 0.05, -0.31), _scene_object("pen", 1, 1.15, 0.1, -0.06, -0.79)], cam
    )
    goal = render_scene(
        [_scene_object("pen", 0, 1.0, 0.11, -0.04, -2.34), _scene_object("pen", 1, 1.15, -0.1, 0.07, -1.78)], cam
    )
    rep_r, rep_g = oracle(real), oracle(goal)
    rs = split_instances("pen", rep_r["pen"]["region"], rep_r["pen"]["core"])
    lengths = sorted(i.extent[0] for i in rs)
    assert lengths[1] / lengths[0] == pytest.approx(1.15, abs=0.04)
    res = match(rep_g, rep_r, real_depth=real.depth_clean, intrinsics=real.intrinsics)
    moves = whole_moves(res.objects)  # they swap places: one goes through a free spot
    assert len(moves) == 2 and not res.unmatched
    for m in moves:
        assert scene_instance(real, "pen", m.pick_pixel) == scene_instance(goal, "pen", m.place_pixel)
    # Without the length term area, elongation and moments swap this pair.
    monkeypatch.setitem(WEIGHTS, "length", 0.0)
    assert _pixel_assignment(real, goal, "pen") == [(0, 1), (1, 0)]


def test_principal_extents_of_a_bar() -> None:
    region = np.zeros((40, 80), bool)
    region[10:14, 5:65] = True
    inst = split_instances("pen", region, None)[0]
    np.testing.assert_allclose(inst.extent, [60.0, 4.0], atol=1e-9)


def _disc(shape: tuple[int, int], centre: tuple[float, float], radius: float) -> np.ndarray:
    vv, uu = np.mgrid[: shape[0], : shape[1]]
    return (uu - centre[0]) ** 2 + (vv - centre[1]) ** 2 <= radius**2


def test_touching_apples_split_by_their_cores() -> None:
    # Real: two apples touching, one connected component with two cores (eroded centres); goal: apart.
    shape = (96, 128)
    kernel = np.ones((7, 7), np.uint8)
    a, b = _disc(shape, (40, 48), 15), _disc(shape, (74, 48), 19)
    real_region = a | b
    assert cv2.connectedComponents(real_region.astype(np.uint8), connectivity=8)[0] == 2  # one object
    ga, gb = _disc(shape, (25, 30), 15), _disc(shape, (95, 65), 19)
    rep_r = {"apple": {"region": real_region, "core": cv2.erode(real_region.astype(np.uint8), kernel) > 0}}
    goal_region = ga | gb
    rep_g = {"apple": {"region": goal_region, "core": cv2.erode(goal_region.astype(np.uint8), kernel) > 0}}
    assert len(split_instances("apple", rep_r["apple"]["region"], rep_r["apple"]["core"])) == 1
    res = match(rep_g, rep_r)
    assert len(res.objects) == 2 and not res.unmatched
    regions = res.instance_regions["real"]["apple"]
    assert len(regions) == 2
    for m in res.objects:
        mine = regions[m.instance]
        truth = a if (mine & a).sum() > (mine & b).sum() else b
        assert (mine & truth).sum() / (mine | truth).sum() > 0.9
        goal_truth = ga if truth is a else gb
        assert res.instance_regions["goal"]["apple"][m.goal_instance][round(m.place_pixel[1]), round(m.place_pixel[0])]
        assert goal_truth[round(m.place_pixel[1]), round(m.place_pixel[0])]
    # With as many instances on both sides nothing is split: one component, one instance.
    same = match(rep_r, rep_r)
    assert len(same.instance_regions["real"]["apple"]) == 1


def test_overlapping_apples_split_at_the_depth_step() -> None:
    # One apple partly hides another: one component and one core, but a depth step of 5 cm between them.
    shape = (96, 128)
    front, back = _disc(shape, (50, 55), 18), _disc(shape, (76, 40), 18)
    region = front | back
    core = cv2.erode(region.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    assert cv2.connectedComponents(core.astype(np.uint8), connectivity=8)[0] == 2  # one core
    depth = np.where(front, 0.40, np.where(back, 0.45, 0.5))
    insts = split_instances("apple", region, core)
    assert len(insts) == 1
    assert len(split_merged(insts, 2)) == 1  # without depth there is nothing to split on
    parts = split_merged(insts, 2, depth)
    assert [p.index for p in parts] == [0, 1]
    for p in parts:
        truth = front if (p.region & front).sum() > (p.region & back).sum() else back
        visible = truth if truth is front else back & ~front
        assert (p.region & visible).sum() / (p.region | visible).sum() > 0.9
    assert parts[0].area >= parts[1].area  # the largest part keeps the component's index


def test_the_smallest_instance_is_a_share_of_the_frame() -> None:
    """A 24 px pen is an object at 64 px and a speck at 1280 x 720, where the same object is hundreds of pixels."""
    from paca.matching import MatchConfig, area_floor

    cfg = MatchConfig()
    assert [area_floor(cfg, s) for s in ((64, 64), (480, 848), (720, 1280), (16, 16))] == [20, 230, 518, 20]
    assert area_floor(MatchConfig(min_area=20), (720, 1280)) == 20
    for shape, expect in (((64, 64), 1), ((720, 1280), 0)):
        pen, goal = np.zeros(shape, bool), np.zeros(shape, bool)
        pen[30:32, 20:32] = True
        goal[30:32, 34:46] = True
        res = match({"pen": {"region": goal}}, {"pen": {"region": pen}})
        assert len(res.objects) == expect, shape
        assert [u.reason for u in res.unmatched] == ["empty_representation"] * 2 * (1 - expect)


@pytest.mark.parametrize("view", ["top-down", "oblique"])
def test_the_table_frame_is_a_pose_on_the_table(view) -> None:
    """The frame the deltas are in: its origin on the table where the optical axis meets it (0.6 m below a
    top-down camera), z the normal towards the camera, and each delta that frame's view of place - pick."""
    camera = top_down_camera(128) if view == "top-down" else oblique_camera(128, tilt_deg=45)
    real, goal, _ = make_goal_pair(["apple", "book"], camera=camera, seed=3)
    mode = "3dof" if view == "top-down" else "6dof"
    extra = {} if mode == "3dof" else {"goal_depth": relative_depth(goal.depth_clean)}
    res = match(oracle(goal), oracle(real), mode=mode, real_depth=real.depth_clean, intrinsics=real.intrinsics,
                **extra)
    assert res.objects and res.table_frame is not None
    axes = Rotation.from_quat(res.table_frame.orientation).as_matrix()
    origin = res.table_frame.position
    normal, offset = res.table_plane
    assert abs(normal @ origin + offset) < 1e-9 and np.allclose(axes[:, 2], normal)
    assert abs(origin[0]) < 1e-9 and abs(origin[1]) < 1e-9  # on the optical axis
    if view == "top-down":
        assert origin[2] == pytest.approx(0.6, abs=0.005)
        assert axes[:, 0] @ [1.0, 0.0, 0.0] > 0.99 and axes[:, 1] @ [0.0, -1.0, 0.0] > 0.99  # x right, y up
    for m in res.objects:
        d = axes.T @ (m.place.position - m.pick.position)
        assert [m.delta["x"], m.delta["y"], m.delta["z"]] == pytest.approx(list(d), abs=1e-9)


def test_the_smallest_instance_counts_the_models_pixels() -> None:
    """A 64 px model's 19 px speck stretched over an 848x480 frame is 19 x 7.5^2 frame pixels, still a speck."""
    from paca.matching import MatchConfig, area_floor

    cfg = MatchConfig()
    assert [area_floor(cfg, (480, 848), d) for d in (1.0, 2.0, 64 / 480, 64 / 848)] == [230, 230, 1125, 3511]
    assert area_floor(MatchConfig(min_area=20), (480, 848), 64 / 480) == 20
    scale = 64 / 480
    for side, expect in ((4, 0), (5, 1)):  # a square of 16 and of 25 model pixels
        n = round(side / scale)
        goal, speck = np.zeros((480, 848), bool), np.zeros((480, 848), bool)
        goal[100:100 + 2 * n, 100:100 + 2 * n] = True
        speck[300:300 + n, 500:500 + n] = True
        res = match({"apple": {"region": goal}}, {"apple": {"region": speck}}, region_scale=scale)
        assert len(res.objects) == expect, side
        assert len(match({"apple": {"region": goal}}, {"apple": {"region": speck}}).objects) == 1


@pytest.mark.parametrize("start", [(50.3, 12.6), (14.7, 50.2)])
def test_an_object_drawn_twice_its_size_is_placed_on_the_drawings_centre(start) -> None:
    """A goal orange drawn as a 16 x 7 px ellipse with its core at one end, the real one a 7 px disc: the
    outlines fit anywhere along the ellipse and the cores pull the disc towards that end, by a different
    amount from each look's region (a robot chased such a place 7 cm each look). The place is the
    drawing's centre."""
    shape = (64, 64)
    goal = np.zeros(shape, np.uint8)
    cv2.ellipse(goal, (36, 34), (8, 3), 20, 0, 360, 1, -1)
    goal = goal.astype(bool)
    end = (36 + 5 * math.cos(math.radians(20)), 34 + 5 * math.sin(math.radians(20)))
    sides = {"goal": {"orange": {"region": goal, "core": goal & _disc(shape, end, 2.0)}},
             "real": {"orange": {"region": _disc(shape, start, 3.5), "core": _disc(shape, start, 1.5)}}}
    vv, uu = np.nonzero(goal)
    for ratio, near in ((MatchConfig().size_ratio, True), (1e9, False)):  # the second: outlines fit as alike
        (m,) = match(sides["goal"], sides["real"], mode="3dof", config=MatchConfig(size_ratio=ratio)).objects
        placed = m.transform[:2, :2] @ np.asarray(start) + m.transform[:2, 3]
        assert (np.linalg.norm(placed - [uu.mean(), vv.mean()]) < 0.3) == near, (ratio, placed)
