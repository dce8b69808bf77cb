"""Shape-aware "in place" (measured rotational symmetry) and picks at the footprint's top centre."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from paca.errors import InputError
from paca.matching import describe, match
from paca.matching.symmetry import (
    CONTINUOUS,
    NONE,
    SYMMETRY_TOLERANCE,
    TWOFOLD,
    at_detail,
    fold_turn,
    footprint_order,
    pair_symmetry,
    symmetry_order,
)
from paca.rearrange import Tolerance, within_tolerance
from paca.scenes import PlanarMove, make_goal_pair, make_scene, oblique_camera, top_down_camera
from tests.test_matching import oracle, relative_depth

TOL = Tolerance()


def _order(word: str, camera, pose=(0.0, 0.0, 0.3)) -> int:
    scene = make_scene([word], camera=camera, seed=1, poses=[pose], margin_px=0)
    mask = scene.masks[word][0]
    return describe(word, 0, mask, np.zeros_like(mask)).symmetry


@pytest.mark.parametrize(("word", "camera", "pose", "order"), [
    ("apple", top_down_camera(64, height=0.45), (0.0, 0.0, 0.3), CONTINUOUS),
    ("orange", top_down_camera(64, height=0.45), (-0.16, -0.16, 0.4), CONTINUOUS),  # stretched by perspective
    ("plate", top_down_camera(256, height=0.35), (0.0, 0.0, 0.3), CONTINUOUS),
    ("apple", oblique_camera(64, tilt_deg=45, distance=0.45), (-0.1, -0.08, 0.4), CONTINUOUS),  # an ellipse
    ("bowl", oblique_camera(256, tilt_deg=45, distance=0.45), (0.0, 0.0, 0.3), CONTINUOUS),
    ("pen", top_down_camera(64, height=0.45), (0.0, 0.0, 0.3), TWOFOLD),
    ("pen", top_down_camera(256, height=0.35), (0.0, 0.0, 0.3), TWOFOLD),
    ("book", top_down_camera(256, height=0.35), (0.0, 0.0, 0.3), TWOFOLD),
    ("keyboard", top_down_camera(64, height=0.45), (0.0, 0.0, 0.3), TWOFOLD),
    ("stapler", oblique_camera(256, tilt_deg=45, distance=0.45), (0.0, 0.0, 0.3), TWOFOLD),
    ("mug", top_down_camera(256, height=0.35), (0.0, 0.0, 0.3), NONE),  # a disc with a handle
    ("mug", oblique_camera(256, tilt_deg=45, distance=0.45), (0.0, 0.0, 0.3), NONE),
    ("spoon", top_down_camera(128, height=0.45), (0.0, 0.0, 0.3), NONE),
    ("fork", top_down_camera(256, height=0.35), (0.0, 0.0, 0.3), NONE),
    ("knife", top_down_camera(256, height=0.35), (0.0, 0.0, 0.3), NONE),  # its blade is wider than its handle
])
def test_symmetry_order_measured_from_the_outline(word, camera, pose, order) -> None:
    assert _order(word, camera, pose) == order


def test_tolerance_and_orders() -> None:
    assert SYMMETRY_TOLERANCE == 0.05
    assert pair_symmetry(CONTINUOUS, NONE) == CONTINUOUS and pair_symmetry(TWOFOLD, NONE) == TWOFOLD
    assert pair_symmetry(NONE, NONE) == NONE and pair_symmetry(TWOFOLD, CONTINUOUS) == CONTINUOUS
    assert math.degrees(fold_turn(math.radians(179.0), TWOFOLD)) == pytest.approx(-1.0)
    assert math.degrees(fold_turn(math.radians(-100.0), TWOFOLD)) == pytest.approx(80.0)
    assert math.degrees(fold_turn(math.radians(179.0), NONE)) == pytest.approx(179.0)
    assert fold_turn(2.5, CONTINUOUS) == 0.0


def test_within_tolerance_judges_the_turn_by_symmetry() -> None:
    def at(theta_deg: float, order: int) -> bool:
        return within_tolerance({"x": 0.005, "y": 0.0, "z": 0.0, "theta": math.radians(theta_deg)}, "m", TOL, order)

    assert at(120.0, CONTINUOUS) and at(-179.0, CONTINUOUS)  # a disc's turn never decides
    assert at(179.0, TWOFOLD) and at(-171.0, TWOFOLD)  # 1 and 9 degrees
    assert not at(169.0, TWOFOLD) and not at(90.0, TWOFOLD)  # 11 and 90 degrees
    assert not at(179.0, NONE) and at(9.0, NONE) and not at(11.0, NONE)
    assert not within_tolerance({"x": 0.03, "y": 0.0, "theta": 0.0}, "m", TOL, CONTINUOUS)  # still 3 cm away
    assert at(9.0, NONE) == within_tolerance({"x": 0.005, "y": 0.0, "theta": math.radians(9.0)}, "m", TOL)


SPREAD = [(-0.1, -0.08, 0.4), (0.1, 0.05, 1.1), (-0.05, 0.12, 2.0)]


def _turned(words, camera, turn_deg, mode, poses=SPREAD, noise=False, erode=3):
    """Real and goal scenes of objects turned in place by `turn_deg` (and shifted 3 mm); the match."""
    moves = [PlanarMove(0.003, 0.0, math.radians(turn_deg))] * len(words)
    real, goal, _ = make_goal_pair(words, camera=camera, seed=2, poses=poses[:len(words)], moves=moves,
                                   noise=noise)
    kwargs = {}
    if mode == "6dof":
        kwargs = dict(real_depth=real.depth, goal_depth=relative_depth(goal.depth_clean), intrinsics=real.intrinsics)
    res = match(oracle(goal, erode), oracle(real, erode), mode=mode, **kwargs)
    return {m.word: m for m in res.objects}, res


@pytest.mark.parametrize("mode", ["3dof", "6dof"])
@pytest.mark.parametrize("turn_deg", [70.0, 180.0, -130.0])
def test_a_disc_turned_any_way_is_in_place(mode, turn_deg) -> None:
    """An apple and a plate turned where they stand: no turn is asked (theta 0) and both are in place."""
    cam = top_down_camera(128, height=0.45) if mode == "3dof" else oblique_camera(128, tilt_deg=45, distance=0.45)
    got, res = _turned(["apple", "plate"], cam, turn_deg, mode, poses=[(-0.1, -0.06, 0.4), (0.09, 0.06, 1.1)])
    assert set(got) == {"apple", "plate"}, res.unmatched
    for m in got.values():
        assert m.symmetry == CONTINUOUS and abs(m.delta["theta"]) < 1e-12, (m.word, m.symmetry, m.delta)
        assert np.allclose(m.transform[:3, :3], np.eye(3), atol=1e-9)
        assert within_tolerance(m.delta, m.units, TOL, m.symmetry), m.delta
        assert m.to_dict()["symmetry"] == CONTINUOUS


@pytest.mark.parametrize("mode", ["3dof", "6dof"])
def test_a_bar_turned_by_a_half_turn_is_in_place_by_a_quarter_turn_not(mode) -> None:
    """A book (a box) turned by 180 degrees reads as 0 and is in place; turned by 90 it is not."""
    cam = top_down_camera(128, height=0.45) if mode == "3dof" else oblique_camera(128, tilt_deg=45, distance=0.45)
    for turn, placed in ((180.0, True), (178.0, True), (90.0, False)):
        got, _ = _turned(["book"], cam, turn, mode, poses=[(0.0, 0.02, 0.4)])
        m = got["book"]
        assert m.symmetry == TWOFOLD, (turn, m.symmetry)
        expected = fold_turn(math.radians(turn), TWOFOLD)
        assert abs(math.degrees(fold_turn(m.delta["theta"] - expected, TWOFOLD))) < 4.0, (turn, m.delta)
        assert abs(m.delta["theta"]) <= math.pi / 2 + 1e-9  # the transform asks the smaller twin
        assert within_tolerance(m.delta, m.units, TOL, m.symmetry) is placed, (turn, m.delta)
        # the place is where the true move sends the pick point, whichever twin was asked
        if m.units == "m":
            assert math.hypot(m.delta["x"], m.delta["y"]) < 0.01, (turn, m.delta)


def test_a_pen_turned_by_a_half_turn_is_in_place_in_pixels() -> None:
    got, _ = _turned(["pen"], top_down_camera(128, height=0.45), 180.0, "3dof", poses=[(0.02, 0.0, 0.7)])
    assert got["pen"].symmetry == TWOFOLD and abs(math.degrees(got["pen"].delta["theta"])) < 4.0
    assert within_tolerance(got["pen"].delta, "px", TOL, TWOFOLD)
    got, _ = _turned(["pen"], top_down_camera(128, height=0.45), 90.0, "3dof", poses=[(0.02, 0.0, 0.7)])
    assert not within_tolerance(got["pen"].delta, "px", TOL, got["pen"].symmetry)


@pytest.mark.parametrize(("mode", "turn_deg"), [("3dof", 100.0), ("3dof", 180.0), ("6dof", 40.0), ("6dof", 180.0)])
def test_a_mugs_turn_counts(mode, turn_deg) -> None:
    """A mug is a disc with a handle: not symmetric, so its turn is asked and decides "in place".

    Obliquely its handle shows beside the body (turns of 0, 40, 180 degrees from the camera's x); pointing
    towards or away from the camera it hides in the outline, which then reads twofold.
    """
    cam = top_down_camera(256, height=0.35) if mode == "3dof" else oblique_camera(256, tilt_deg=45, distance=0.45)
    got, res = _turned(["mug"], cam, turn_deg, mode, poses=[(-0.02, 0.0, 0.0 if mode == "6dof" else 0.2)])
    m = got["mug"]
    assert m.symmetry == NONE, res.instances
    err = abs(math.degrees(fold_turn(m.delta["theta"] - math.radians(turn_deg), NONE)))
    assert err < 6.0, (turn_deg, math.degrees(m.delta["theta"]))
    assert not within_tolerance(m.delta, m.units, TOL, m.symmetry)


# --- picks ----------------------------------------------------------------------------------------------

def _top_centre(scene, word: str, instance: int) -> np.ndarray:
    obj = scene.objects[scene.find(word, instance)]
    return (scene.poses[word][instance].camera_from_object @ np.array([0.0, 0.0, obj.top, 1.0]))[:3]


def _visible_mean(scene, word: str, instance: int) -> np.ndarray:
    cam = scene.camera
    vv, uu = np.nonzero(scene.masks[word][instance])
    z = scene.depth_clean[vv, uu].astype(np.float64)
    return np.stack([(uu - cam.cx) / cam.fx * z, (vv - cam.cy) / cam.fy * z, z], axis=1).mean(axis=0)


PICK_SETS = (["apple", "book", "mug"], ["cup", "stapler", "plate"], ["bowl", "keyboard", "orange"])


@pytest.mark.parametrize("words", PICK_SETS)
@pytest.mark.parametrize(("view", "noise", "limit"), [("top-down", True, 0.005), ("oblique", False, 0.005),
                                                      ("oblique", True, 0.016)])
def test_pick_at_the_top_centre(words, view, noise, limit) -> None:
    """The pick is above the footprint's centre at the object's top, within 5 mm of the true top centre from
    above (noisy depth) and obliquely (clean depth), where the mean of the visible points was 1-4 cm off;
    sensor dropout at the far rim of a top leaves up to 1.6 cm obliquely. The place is T x pick, and the
    true move sends the true top centre there."""
    if view == "top-down":
        cam, mode = top_down_camera(256, height=0.6), "3dof"
    else:
        cam, mode = oblique_camera(256, tilt_deg=45, distance=0.6), "6dof"
    moves = [PlanarMove(0.03, -0.02, math.radians(40))] * 3
    real, goal, truth = make_goal_pair(words, camera=cam, seed=5, moves=moves, noise=noise, min_visible=0.98)
    kwargs = dict(real_depth=real.depth, intrinsics=real.intrinsics)
    if mode == "6dof":
        kwargs["goal_depth"] = relative_depth(goal.depth_clean)
    res = match(oracle(goal), oracle(real), mode=mode, **kwargs)
    assert not res.unmatched and len(res.objects) == 3
    n = res.table_plane[0]
    for m in res.objects:
        top = _top_centre(real, m.word, m.instance)
        err = float(np.linalg.norm(m.pick.position - top))
        assert err < limit, (m.word, err)
        if view == "oblique":  # what the pick used to be: the camera-facing side at mid-height
            assert err < float(np.linalg.norm(_visible_mean(real, m.word, m.instance) - top)) - 0.005, m.word
        np.testing.assert_allclose(m.place.position, m.transform[:3, :3] @ m.pick.position + m.transform[:3, 3])
        gt = truth[real.find(m.word, m.instance)]
        assert np.linalg.norm(m.place.position - (gt.camera_transform @ np.append(top, 1.0))[:3]) < limit + 0.004
        # the grasp approaches along -normal, its x along the footprint's principal axis
        grasp = Rotation.from_quat(m.pick.orientation).as_matrix()
        np.testing.assert_allclose(grasp[:, 2], -n, atol=1e-9)
    picks = [tuple(np.round(m.pick.position, 3)) for m in res.objects]
    assert len(set(picks)) == len(picks)


def test_pick_axis_follows_a_bar() -> None:
    """The grasp's x axis lies along a keyboard's long side, whichever way the camera sees it."""
    cam = oblique_camera(256, tilt_deg=45, distance=0.6)
    real, goal, _ = make_goal_pair(["keyboard"], camera=cam, seed=5, poses=[(0.0, 0.05, 0.6)],
                                   moves=[PlanarMove(0.03, 0.0, 0.3)])
    res = match(oracle(goal), oracle(real), mode="6dof", real_depth=real.depth,
                goal_depth=relative_depth(goal.depth_clean), intrinsics=real.intrinsics)
    x = Rotation.from_quat(res.objects[0].pick.orientation).as_matrix()[:, 0]
    long_side = real.poses["keyboard"][0].camera_from_object[:3, 0]
    assert abs(float(x @ long_side)) > math.cos(math.radians(3.0))


@pytest.mark.parametrize("bleed_px", [0, 4, 8])
def test_a_region_that_bleeds_onto_the_table_keeps_its_pick(bleed_px) -> None:
    """Attention regions run past the object onto the table. Off the camera's axis those table pixels land
    beyond the object's far edge, by the parallax of its height, and the pick moved with them (1.7 cm for an
    orange at 848x480); table-level points are left out of the pick's footprint, so it stays within 5 mm of
    the true top centre however far the region bleeds."""
    import cv2

    cam = top_down_camera(256, height=0.6)
    poses = [(0.0, -0.17, 0.0), (0.16, 0.1, 0.5), (-0.15, 0.05, 1.0)]
    real, goal, _ = make_goal_pair(["orange", "apple", "book"], camera=cam, seed=5, poses=poses,
                                   moves=[PlanarMove(0.03, -0.02, 0.4)] * 3, min_visible=0.98)
    kernel = np.ones((2 * bleed_px + 1,) * 2, np.uint8)
    seen = {w: {"region": cv2.dilate(r["region"].astype(np.uint8), kernel).astype(bool), "core": r["core"]}
            for w, r in oracle(real).items()}
    res = match(oracle(goal), seen, mode="3dof", real_depth=real.depth, intrinsics=real.intrinsics)
    assert not res.unmatched and len(res.objects) == 3
    for m in res.objects:
        err = float(np.linalg.norm(m.pick.position - _top_centre(real, m.word, m.instance)))
        assert err < 0.005, (m.word, bleed_px, err)


@pytest.mark.parametrize("mode", ["3dof", "6dof"])
def test_a_pick_next_to_another_object_moves_where_a_gripper_takes_only_its_own(mode) -> None:
    """A pen 1.5 cm from a book, its region spilling onto the book (as attention does): the footprint's
    centre lies over the book's edge, where a gripper closing would take the book. The pick moves across
    the pen's own footprint, clear of the book; with no clearance asked it takes the book."""
    import cv2

    from paca.matching import MatchConfig
    from paca.scenes import object_under

    cam = top_down_camera(256, height=0.6)
    real, goal, _ = make_goal_pair(["book", "pen"], camera=cam, seed=5, poses=[(0.0, 0.0, 0.0), (0.0, 0.09, 0.0)],
                                   moves=[PlanarMove(0.0, -0.25, 0.0), PlanarMove(0.05, 0.2, 0.0)], size_jitter=0.0)
    seen = oracle(real)
    spill = cv2.dilate(seen["pen"]["region"].astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool)
    seen["pen"] = {"region": spill, "core": seen["pen"]["core"]}  # 7 px (1.6 cm) all round: onto the book
    kwargs = dict(real_depth=real.depth, intrinsics=real.intrinsics)
    if mode == "6dof":  # seen from above, a relative goal depth has no slope to scale by: metric
        kwargs |= dict(goal_depth=goal.depth_clean, goal_depth_kind="metric")

    def pen_pick(clearance: float) -> np.ndarray:
        res = match(oracle(goal), seen, mode=mode, config=MatchConfig(grip_clearance_m=clearance), **kwargs)
        pen = next(m for m in res.objects if m.word == "pen")
        np.testing.assert_allclose(pen.place.position, pen.transform[:3, :3] @ pen.pick.position + pen.transform[:3, 3])
        return pen.pick.position

    assert object_under(real, pen_pick(0.0)) == ("book", 0)  # the centre of what the region covers
    assert object_under(real, pen_pick(MatchConfig().grip_clearance_m)) == ("pen", 0)


DRAWN_CUP = Path(__file__).parent / "data" / "toy_goal_cup_848x480.png"  # the toy model's goal cup, an 848x480 frame


def test_a_drawn_outline_is_judged_at_the_detail_it_was_drawn_at() -> None:
    """The toy model drew this cup at 64 px; mapped onto the frame's 480 px square its wobbles are 7.5 px wide."""
    mask = cv2.imread(str(DRAWN_CUP), cv2.IMREAD_GRAYSCALE) > 127
    cup = describe("cup", 0, mask, np.zeros_like(mask))
    assert cup.area == 13586 and cup.symmetry == NONE  # at the frame's pixels no drawn disc fits itself
    cup.detail = 64 / 480
    del cup.symmetry  # a cached_property: measured again at the new detail
    assert cup.symmetry == CONTINUOUS
    assert symmetry_order(mask, cup.elongation, detail=64 / 480) == CONTINUOUS
    assert at_detail(mask, 64 / 480).shape == (18, 17) and at_detail(mask, 1.5) is mask


@pytest.mark.parametrize(("word", "order"), [("fork", NONE), ("spoon", NONE), ("book", TWOFOLD), ("plate", CONTINUOUS)])
def test_an_outline_stretched_from_64_px_keeps_its_order_at_its_detail(word, order) -> None:
    """What the 64 px view reads, the same outline stretched to 480 px reads at detail 64 / 480."""
    scene = make_scene([word], camera=top_down_camera(64, height=0.45), seed=1, poses=[(0.0, 0.0, 0.3)], margin_px=0)
    small = scene.masks[word][0]
    big = cv2.resize(small.astype(np.float32), (480, 480), interpolation=cv2.INTER_LINEAR) > 0.5
    inst = describe(word, 0, big, np.zeros_like(big))
    assert describe(word, 0, small, np.zeros_like(small)).symmetry == order
    assert symmetry_order(big, inst.elongation, detail=64 / 480) == order


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), 1e9, "x", None])
def test_a_bad_region_scale_is_refused_by_name(bad) -> None:
    real, goal, _ = make_goal_pair(["apple"], camera=top_down_camera(64, height=0.45), seed=2)
    with pytest.raises(InputError) as err:
        match(oracle(goal), oracle(real), region_scale=bad)
    assert err.value.field == "region_scale"


def test_the_match_judges_every_instance_at_the_region_scale() -> None:
    real, goal, _ = make_goal_pair(["apple", "book"], camera=top_down_camera(256, height=0.45), seed=2)
    res = match(oracle(goal), oracle(real), region_scale=0.25)  # a 64 px model on a 256 px frame
    details = [inst.detail for side in res.instances.values() for insts in side.values() for inst in insts]
    assert len(details) == 4 and set(details) == {0.25}
    res = match(oracle(goal), oracle(real), region_scale=2.0)  # a model working finer than the frame: the frame's
    assert {i.detail for side in res.instances.values() for insts in side.values() for i in insts} == {1.0}


def test_a_top_down_mouse_whose_outline_reads_round_is_turned_by_its_footprint() -> None:
    """At 64 px a mouse (10 x 6 cm, 12 x 7 px) fits its squash-free self under any turn; its footprint lifted
    through the real depth does not (sqrt(l2/l1) about 0.6), so in 3-DoF the turn is asked, modulo a half turn."""
    cam = top_down_camera(64, height=0.45)
    pose = (0.02, 0.0, 0.3)
    assert _order("mouse", cam, pose) == CONTINUOUS  # the outline alone: round
    real, goal, _ = make_goal_pair(["mouse"], camera=cam, seed=2, poses=[pose], noise=True,
                                   moves=[PlanarMove(0.003, 0.0, math.radians(60.0))])
    depth = dict(real_depth=real.depth, intrinsics=real.intrinsics)
    m = match(oracle(goal, 0), oracle(real, 0), mode="3dof", **depth).objects[0]
    assert m.symmetry == TWOFOLD, m.symmetry
    assert abs(math.degrees(fold_turn(m.delta["theta"] - math.radians(60.0), TWOFOLD))) < 15.0, m.delta
    assert not within_tolerance(m.delta, m.units, TOL, m.symmetry)
    plain = match(oracle(goal, 0), oracle(real, 0), mode="3dof").objects[0]  # in pixels: no footprint to tell by
    assert plain.symmetry == CONTINUOUS and plain.delta["theta"] == 0.0


@pytest.mark.parametrize("seed", [4, 5])
def test_round_objects_seen_from_above_stay_round_with_depth(seed) -> None:
    """Plate, apple, orange, cup and mug: their footprints are round too (0.74 or more), so none is asked to turn."""
    cam = top_down_camera(64, height=0.45)
    poses = [(-0.16, -0.16, 0.4), (0.16, -0.16, 1.0), (-0.16, 0.14, -2.0), (0.15, 0.15, 0.5), (0.0, 0.0, 2.5)]
    moves = [PlanarMove(0.03, 0.02, math.radians(a)) for a in (70.0, -130.0, 35.0, 100.0, -60.0)]
    real, goal, _ = make_goal_pair(["plate", "apple", "orange", "cup", "mug"], camera=cam, seed=seed, poses=poses,
                                   moves=moves, noise=True)
    res = match(oracle(goal), oracle(real), mode="3dof", real_depth=real.depth, intrinsics=real.intrinsics)
    assert not res.unmatched and len(res.objects) == 5
    for m in res.objects:
        assert m.symmetry == CONTINUOUS and abs(m.delta["theta"]) < 1e-9, (m.word, m.symmetry, m.delta)


def test_footprint_order_rules_out_round_only_where_the_real_outline_reads_round() -> None:
    assert footprint_order(CONTINUOUS, CONTINUOUS, 0.6) == TWOFOLD
    assert footprint_order(CONTINUOUS, NONE, 0.6) == TWOFOLD
    assert footprint_order(CONTINUOUS, CONTINUOUS, 0.9) == CONTINUOUS
    assert footprint_order(CONTINUOUS, CONTINUOUS, 0.2) == CONTINUOUS  # a blob over a pen: no turn in its outline
    assert footprint_order(CONTINUOUS, TWOFOLD, None) == CONTINUOUS  # no depth: the outlines' reading stands
    assert footprint_order(TWOFOLD, CONTINUOUS, 0.1) == CONTINUOUS  # a pen whose goal blob holds no turn
    assert footprint_order(NONE, NONE, 0.6) == NONE


def test_a_region_that_cuts_its_object_gives_no_footprint_to_turn_by() -> None:
    """A plate's region shifted half off it: its footprint is a lens of the plate (elongated), and the
    ring around the region stands on the plate, so `cut_by_region` says so; the whole region does not."""
    from paca.matching import spatial
    from paca.matching.config import MatchConfig
    from paca.matching.fit import TableGeometry
    from paca.matching.types import Intrinsics

    scene = make_scene(["plate"], camera=top_down_camera(64, height=0.45), seed=3, poses=[(0.0, 0.0, 0.0)],
                       noise=True)
    mask = scene.masks["plate"][0]
    k = Intrinsics(*scene.intrinsics)
    geo = TableGeometry(k, scene.depth, ~mask, MatchConfig())
    whole = describe("plate", 0, mask, np.zeros_like(mask))
    lens = describe("plate", 0, np.roll(mask, 12, axis=1), np.zeros_like(mask))
    assert not spatial.cut_by_region(whole, scene.depth, k, geo.plane)
    assert spatial.cut_by_region(lens, scene.depth, k, geo.plane)
    fp = spatial.footprint(lens, scene.depth, k, geo.plane, fill=True)
    assert fp is not None and fp.shape.elongation < 0.7  # what the rule would have read as a mouse
