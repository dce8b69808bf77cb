"""Synthetic scenes: determinism, exact geometry, goal moves, the sim robot's move, depth noise."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from paca.scenes import (
    DepthNoise,
    PlanarMove,
    Primitive,
    SceneObject,
    apply_camera_transform,
    instance_at,
    make_goal_pair,
    make_scene,
    move_instance,
    objects_in_place,
    oblique_camera,
    pick_and_place,
    render_scene,
    top_down_camera,
)


def _centroid(mask: np.ndarray) -> np.ndarray:
    vv, uu = np.nonzero(mask)
    return np.array([uu.mean(), vv.mean()])


@pytest.mark.parametrize("name", ["dining", "fruit", "office"])
def test_same_seed_same_bytes(name: str) -> None:
    cam = oblique_camera(128, tilt_deg=40)
    a = make_scene(name, camera=cam, seed=11, noise=True)
    b = make_scene(name, camera=cam, seed=11, noise=True)
    assert a.rgb.tobytes() == b.rgb.tobytes()
    assert a.depth.tobytes() == b.depth.tobytes()
    c = make_scene(name, camera=cam, seed=12, noise=True)
    assert a.rgb.tobytes() != c.rgb.tobytes()


def test_scene_fields() -> None:
    s = make_scene(["apple", "apple", "orange", "plate"], camera=top_down_camera(128), seed=3)
    assert s.prompt == "apple, orange, plate"
    assert s.rgb.shape == (128, 128, 3) and s.rgb.dtype == np.uint8
    assert s.depth.shape == (128, 128) and s.depth.dtype == np.float32
    assert [len(s.masks[w]) for w in ("apple", "orange", "plate")] == [2, 1, 1]
    assert len(s.poses["apple"]) == 2
    # Instance masks are disjoint (one z-buffer) and every object is visible.
    stack = np.stack([m for ms in s.masks.values() for m in ms])
    assert stack.sum(axis=0).max() == 1
    assert all(m.sum() > 20 for m in stack)
    n, d = s.table_plane
    np.testing.assert_allclose(n, [0, 0, -1], atol=1e-12)
    assert d == pytest.approx(0.6)


def test_bare_table_depth_is_camera_height() -> None:
    s = make_scene(
        ["plate"],
        camera=top_down_camera(128, height=0.55),
        seed=0,
        poses=[(5.0, 5.0, 0.0)],
        table_size=(20.0, 20.0),
    )
    assert not s.masks["plate"][0].any()
    np.testing.assert_allclose(s.depth, 0.55, atol=1e-6, rtol=0)


def test_oblique_table_depth_matches_plane() -> None:
    cam = oblique_camera(96, tilt_deg=45, distance=0.6)
    s = make_scene(["apple"], camera=cam, seed=0, poses=[(3.0, 3.0, 0.0)], table_size=(0.6, 0.6))
    n, d = s.table_plane
    vv, uu = np.nonzero(s.depth > 0)
    z = s.depth[vv, uu].astype(np.float64)
    pts = np.stack([(uu - cam.cx) / cam.fx * z, (vv - cam.cy) / cam.fy * z, z], axis=1)
    np.testing.assert_allclose(pts @ n + d, 0.0, atol=2e-6)


def _polygon_centroid(pts: np.ndarray) -> np.ndarray:
    x, y = pts[:, 0], pts[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = cross.sum() / 2.0
    return np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (6.0 * area)


@pytest.mark.parametrize("cam", [top_down_camera(256), oblique_camera(256, tilt_deg=50)])
def test_mask_centroid_matches_projection(cam) -> None:
    # A 1 mm disc: its mask is the perspective image of its top circle, projected here from the pose.
    disc = SceneObject(
        "plate",
        0,
        0.05,
        -0.03,
        0.4,
        (Primitive("cylinder", (0.0, 0.0, 0.0005), (0.09, 0.09, 0.001), (230, 230, 230)),),
        (230, 230, 230),
    )
    s = render_scene([disc], cam)
    pose = s.poses["plate"][0].camera_from_object
    ring = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    circle = np.stack([0.09 * np.cos(ring), 0.09 * np.sin(ring), np.full_like(ring, 0.001), np.ones_like(ring)])
    pc = (pose @ circle)[:3]
    outline = np.stack([cam.fx * pc[0] / pc[2] + cam.cx, cam.fy * pc[1] / pc[2] + cam.cy], axis=1)
    assert np.linalg.norm(_centroid(s.masks["plate"][0]) - _polygon_centroid(outline)) < 1.0
    # The projected centre itself is close too, but perspective shifts an oblique ellipse's centroid.
    centre = pose @ np.array([0.0, 0.0, 0.001, 1.0])
    proj = np.array([cam.fx * centre[0] / centre[2] + cam.cx, cam.fy * centre[1] / centre[2] + cam.cy])
    assert np.linalg.norm(_centroid(s.masks["plate"][0]) - proj) < 6.0


def test_goal_pair_known_moves() -> None:
    cam = top_down_camera(256)
    moves = [PlanarMove(0.1, -0.05, 0.3), PlanarMove(0.08, -0.07, -1.0)]
    real, goal, truth = make_goal_pair(
        ["book", "apple"], camera=cam, seed=2, poses=[(-0.1, 0.05, 0.0), (0.12, -0.08, 0.5)], moves=moves
    )
    for t, m in zip(truth, moves, strict=True):
        assert (t.move.dx, t.move.dy) == pytest.approx((m.dx, m.dy))
        assert t.move.dtheta == pytest.approx(m.dtheta)
    # The book's goal pose equals the table transform applied to its real pose.
    t_book = truth[0].table_transform
    np.testing.assert_allclose(
        t_book @ real.poses["book"][0].table_from_object, goal.poses["book"][0].table_from_object, atol=1e-12
    )
    # Its goal mask centroid lands where the camera transform sends the real centroid (flat box, top-down).
    c_real = real.poses["book"][0].camera_from_object @ np.array([0, 0, 0.03, 1.0])
    c_goal = truth[0].camera_transform @ c_real
    proj = np.array([cam.fx * c_goal[0] / c_goal[2] + cam.cx, cam.fy * c_goal[1] / c_goal[2] + cam.cy])
    assert np.linalg.norm(_centroid(goal.masks["book"][0]) - proj) < 1.5


def test_random_goal_has_no_overlap() -> None:
    real, goal, truth = make_goal_pair("fruit", camera=top_down_camera(128), seed=5)
    assert len(truth) == len(real.objects) == len(goal.objects)
    for i, a in enumerate(goal.objects):
        for b in goal.objects[i + 1 :]:
            assert math.hypot(a.x - b.x, a.y - b.y) >= a.radius + b.radius
    for t in truth:
        g = goal.poses[t.word][t.instance]
        r = real.poses[t.word][t.instance]
        assert (g.x - r.x, g.y - r.y) == pytest.approx((t.move.dx, t.move.dy))


def test_move_instance_rerenders() -> None:
    cam = top_down_camera(128)
    s = make_scene(["apple", "orange"], camera=cam, seed=4, poses=[(0.0, 0.0, 0.0), (0.15, 0.15, 0.0)])
    before = _centroid(s.masks["apple"][0])
    moved = move_instance(s, "apple", 0, PlanarMove(-0.1, 0.05, 0.0))
    after = _centroid(moved.masks["apple"][0])
    # Top-down, table x -> +u and table y -> -v; a 6 cm tall apple top sits at depth 0.54.
    scale = cam.fx / (0.6 - 0.06)
    np.testing.assert_allclose(after - before, [-0.1 * scale, -0.05 * scale], atol=0.75)
    assert moved.objects[1].x == s.objects[1].x and moved.revision == 1
    # A plan's camera-frame 4x4 applied by the sim robot gives the same scene.
    _, _, truth = make_goal_pair(
        ["apple", "orange"],
        camera=cam,
        seed=4,
        poses=[(0.0, 0.0, 0.0), (0.15, 0.15, 0.0)],
        moves=[PlanarMove(-0.1, 0.05, 0.0), PlanarMove(0, 0, 0)],
    )
    via_matrix = apply_camera_transform(s, "apple", 0, truth[0].camera_transform)
    np.testing.assert_array_equal(via_matrix.masks["apple"][0], moved.masks["apple"][0])


def test_noise_holes_and_bounds() -> None:
    noise = DepthNoise(sigma_coeff=0.005, clip_sigmas=3.0)
    s = make_scene("dining", camera=oblique_camera(256, tilt_deg=45), seed=6, noise=noise)
    clean, noisy = s.depth_clean.astype(np.float64), s.depth.astype(np.float64)
    holes = (noisy == 0) & (clean > 0)
    assert 0.001 < holes.mean() < 0.1
    both = (noisy > 0) & (clean > 0)
    err = np.abs(noisy - clean)[both]
    bound = 3.0 * 0.005 * clean[both] ** 2 + 1e-6
    assert np.all(err <= bound)
    assert err.std() > 0.2 * 0.005 * np.median(clean[both]) ** 2
    # Holes gather at depth edges: object outlines lose a larger share than the table interior.
    edge = np.zeros_like(holes)
    for ms in s.masks.values():
        for m in ms:
            m8 = m.astype(np.uint8)
            edge |= (cv2.dilate(m8, np.ones((3, 3), np.uint8)) - cv2.erode(m8, np.ones((3, 3), np.uint8))) > 0
    assert holes[edge].mean() > 5 * holes[~edge].mean()



def test_a_pick_takes_the_object_under_it_once() -> None:
    """The sim's gripper: the object of the word at the pick position, nothing when none is there."""
    cam = top_down_camera(128)
    scene = make_scene(["apple", "orange"], camera=cam, seed=0, poses=[(-0.1, 0.0, 0.0), (0.12, 0.05, 0.0)])
    apple, orange = scene.objects

    def at(x: float, y: float) -> np.ndarray:
        return (cam.camera_from_table @ np.array([x, y, 0.03, 1.0]))[:3]

    assert instance_at(scene, "apple", at(-0.09, 0.01)) == apple.instance
    with pytest.raises(KeyError, match="no 'apple' at the pick position"):
        instance_at(scene, "apple", at(orange.x, orange.y))  # an apple region spilling onto the orange
    shift = np.eye(4)
    shift[:3, 3] = cam.camera_from_table[:3, :3] @ np.array([0.0, -0.1, 0.0])  # 10 cm along -y on the table
    taken: dict = {}
    moved, first = pick_and_place(scene, "apple", at(-0.1, 0.0), shift, taken, ("apple", 0))
    # Where it now stands: another entry (the matcher saw two apples in one) leaves it; the same entry's
    # second move (a swap's, on from its free spot) takes it on.
    again, second = pick_and_place(moved, "apple", at(-0.1, -0.1), shift, taken, ("apple", 1))
    assert first == apple.instance and second is None and again is moved
    assert moved.objects[0].y == pytest.approx(-0.1, abs=1e-9) and moved.objects[0].x == pytest.approx(-0.1)
    on, third = pick_and_place(moved, "apple", at(-0.1, -0.1), shift, taken, ("apple", 0))
    assert third == apple.instance and on.objects[0].y == pytest.approx(-0.2, abs=1e-9)
    # Judged per object: the spurious entry on the orange judges nothing; the orange has no entry of its own.
    entries = [("apple", at(-0.1, 0.0), True), ("apple", at(orange.x, orange.y), False)]
    assert objects_in_place(scene, entries) == [True, False]


def test_named_objects_whose_seed_cannot_lay_them_out_get_the_next_layout():
    """Seed 4 cannot fit an apple, an orange and a plate in the toy top-down view; the demo still gets a table."""
    from paca.scenes.world import LAYOUT_STRIDE, world_camera, world_scene

    words = ["apple", "orange", "plate"]
    with pytest.raises(ValueError, match="without overlap"):
        make_scene(words, camera=world_camera("3dof"), seed=4, margin_px=1.0, table_size=(1.6, 1.6))
    scene = world_scene(words, "3dof", 4)
    assert scene.seed == 4 + LAYOUT_STRIDE and scene.words == words
    assert all(int(np.sum(scene.masks[w][0])) > 20 for w in words)
    assert world_scene(words, "3dof", 5).seed == 5  # a seed that fits keeps its own layout


def test_toy_layouts_keep_every_footprint_on_the_table() -> None:
    """The oblique toy table is 0.6 x 0.5 m and seen whole: no object overhangs its edge (a robot cannot put
    down, nor PACA place, what stands half off the table)."""
    from paca.scenes.world import world_scene, world_table

    half = np.asarray(world_table("6dof")) / 2
    worst = 0.0
    for seed in range(40):
        scene = world_scene(None, "6dof", 2**31 + seed)
        for obj in scene.objects:
            worst = max(worst, float(np.max(np.abs(obj.footprint_corners()) - half)))
    assert worst <= 0.0, worst
