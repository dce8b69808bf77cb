"""Plans an arm can carry out (paca.matching.order): places on no other object, moves in an order, swaps
through a free spot, fruit carried on a plate, toppled objects, words out of view; oracle regions of
seeded top-down tables with metric depth, so each rule is seen alone."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from paca.matching import NOT_SEEN, OFF_TABLE, PLACE_TAKEN, SHARED_PICK, MatchConfig, OrderConfig, match
from paca.matching.order import _SCALE, QUANTUM_M, _grown, _Shifts
from paca.matching.tolerance import Tolerance
from paca.rearrange import in_place, is_done
from paca.scenes import Primitive, SceneObject, build_object, render_scene, top_down_camera
from paca.scenes.world import world_camera, world_table
from tests.test_matching import oracle, relative_depth

CAM = top_down_camera(256)


def obj(word: str, x: float, y: float, theta: float = 0.0, lift: float = 0.0) -> SceneObject:
    """An instance at (x, y), its parts raised by `lift` (it stands on something that high)."""
    o = build_object(word, 0, np.random.default_rng(0), size_jitter=0.0, x=x, y=y, theta=theta)
    if lift:
        o = replace(o, primitives=tuple(Primitive(p.shape, (p.centre[0], p.centre[1], p.centre[2] + lift), p.size,
                                                  p.colour, p.yaw) for p in o.primitives))
    return o


def table(*objects: SceneObject):
    counts: dict[str, int] = {}
    out = []
    for o in objects:
        out.append(replace(o, instance=counts.get(o.word, 0)))
        counts[o.word] = counts.get(o.word, 0) + 1
    return render_scene(out, CAM)


def plan(real, goal, **kw):
    return match(oracle(goal), oracle(real), mode="3dof", real_depth=real.depth, intrinsics=real.intrinsics, **kw)


def ends(res, real) -> list[np.ndarray]:
    """Where each object of `real` ends (table x, y) when the plan's moves are carried out in order."""
    out = []
    for o in real.objects:
        t = np.eye(4)
        for m in sorted((m for m in res.objects if (m.word, m.instance) == (o.word, o.instance) and m.step),
                        key=lambda m: m.step):
            t = m.transform @ t
        table_t = real.camera.table_from_camera @ t @ real.camera.camera_from_table
        out.append((table_t @ np.array([o.x, o.y, 0.0, 1.0]))[:2])
    return out


def steps(res) -> list[tuple[str, int]]:
    return [(m.word, m.step) for m in res.objects]


def test_two_places_in_one_footprint_stack_nothing_the_worse_fit_is_reported():
    real = table(obj("apple", -0.15, 0.1), obj("orange", 0.15, 0.1))
    goal = table(obj("apple", 0.0, -0.1), obj("orange", 0.01, -0.1))  # the goal draws both in one place
    res = plan(real, goal)
    assert [(u.word, u.reason) for u in res.unmatched] == [("orange", PLACE_TAKEN)] or \
        [(u.word, u.reason) for u in res.unmatched] == [("apple", PLACE_TAKEN)]
    assert len(res.objects) == 1 and res.objects[0].step == 1
    assert "apple#0" in res.unmatched[0].detail or "orange#0" in res.unmatched[0].detail
    assert not is_done([True], [u.reason for u in res.unmatched])  # a place taken keeps the task open
    apart = plan(real, table(obj("apple", 0.0, -0.1), obj("orange", 0.12, -0.1)))  # the same, a hand apart
    assert not apart.unmatched and [m.step for m in apart.objects] == [1, 2]


def test_a_place_on_an_object_still_to_move_waits_for_it():
    real = table(obj("apple", -0.15, 0.0), obj("orange", 0.1, 0.0))
    goal = table(obj("apple", 0.1, 0.0), obj("orange", 0.1, -0.18))  # the apple goes where the orange stands
    res = plan(real, goal)
    assert not res.unmatched
    assert steps(res) == [("orange", 1), ("apple", 2)]


def test_a_place_against_an_object_still_to_move_waits_for_it():
    """Set down 3 mm from the orange (no share of its footprint), the apple would roll against it when the
    orange is picked: it waits for the orange to leave."""
    real = table(obj("apple", -0.15, 0.12), obj("orange", 0.0, 0.0))
    goal = table(obj("apple", -0.076, 0.0), obj("orange", 0.15, -0.15))  # footprints 3 mm apart
    res = plan(real, goal)
    assert not res.unmatched
    assert steps(res) == [("orange", 1), ("apple", 2)]
    overlapping_only = plan(real, goal, config=MatchConfig(order=OrderConfig(block_gap_m=0.0)))
    assert steps(overlapping_only) == [("apple", 1), ("orange", 2)]


def test_a_swap_goes_through_a_free_spot_clear_of_everything_and_on_to_its_goal_in_the_same_plan():
    real = table(obj("apple", -0.1, 0.0), obj("orange", 0.1, 0.0), obj("mug", 0.0, 0.17))
    goal = table(obj("apple", 0.1, 0.0), obj("orange", -0.1, 0.0), obj("mug", 0.0, 0.17))
    res = plan(real, goal)
    assert not res.unmatched
    moving = [m for m in res.objects if m.step]
    assert [m.step for m in moving] == [1, 2, 3] and [m.staged for m in moving] == [True, False, False]
    staged, other, on = moving
    assert (on.word, on.instance) == (staged.word, staged.instance) and other.word != staged.word
    assert staged.delta["theta"] == 0.0 and math.hypot(staged.delta["x"], staged.delta["y"]) >= 0.03
    # The free spot keeps clear of every object where it stands now and where it will stand.
    place = np.asarray(staged.place.position)
    on_table = real.camera.table_from_camera @ np.append(place, 1.0)
    for o in [*real.objects, goal.objects[1]]:
        if o.word != staged.word:
            assert math.hypot(on_table[0] - o.x, on_table[1] - o.y) > o.radius + 0.02, o.word
    assert not in_place(staged, Tolerance()) and not in_place(on, Tolerance())
    # Its second move picks it where the first put it down, after the other has left its goal, and puts it there.
    assert np.allclose(on.pick.position, staged.place.position, atol=1e-9)
    start = np.append(staged.pick.position, 1.0)
    assert np.allclose(on.transform @ staged.transform @ start, np.append(on.place.position, 1.0), atol=1e-6)
    for o, end in zip(real.objects, ends(res, real), strict=True):
        aim = next(g for g in goal.objects if g.word == o.word)
        assert math.hypot(end[0] - aim.x, end[1] - aim.y) < 0.01, o.word
    # The next look, with both at their goals, finds nothing left to move.
    after = table(*(goal.objects[[g.word for g in goal.objects].index(o.word)] for o in real.objects))
    again = plan(after, goal, track=res.track)
    assert not again.unmatched and [m for m in again.objects if m.step] == []


def test_a_swap_with_no_free_spot_moves_neither_onto_the_other():
    real = table(obj("apple", -0.1, 0.0), obj("orange", 0.1, 0.0))
    goal = table(obj("apple", 0.1, 0.0), obj("orange", -0.1, 0.0))
    res = plan(real, goal, config=MatchConfig(order=OrderConfig(free_reach_m=0.0)))
    assert sorted((u.word, u.reason) for u in res.unmatched) == [("apple", PLACE_TAKEN), ("orange", PLACE_TAKEN)]
    assert [m.word for m in res.objects if m.step] == []  # neither is carried onto the other, nor half a swap


def test_a_place_a_little_on_another_object_is_shifted_off_it_within_the_tolerance():
    real = table(obj("apple", -0.15, 0.1), obj("orange", 0.15, 0.1), obj("mug", 0.0, -0.1))
    mug = real.objects[2]
    # The goal draws the apple touching the mug, which stays: 1 cm into it.
    touching = mug.radius + obj("apple", 0, 0).radius - 0.01
    goal = table(obj("apple", touching, -0.1), obj("orange", 0.15, 0.1), obj("mug", 0.0, -0.1))
    rigid = plan(real, goal, config=MatchConfig(order=OrderConfig(nudge_of_tolerance=0.0, clash_share=1.0)))
    res = plan(real, goal)
    assert not res.unmatched
    (apple,) = [m for m in res.objects if m.word == "apple"]
    (drawn,) = [m for m in rigid.objects if m.word == "apple"]
    shift = np.subtract(apple.place.position, drawn.place.position)
    assert 0.009 <= np.linalg.norm(shift) <= Tolerance().translation_m  # off the mug, no farther than needed
    to_mug = np.subtract(real.camera.camera_from_table @ np.array([mug.x, mug.y, 0.0, 1.0]), 1.0)[:3]
    assert np.dot(shift, np.asarray(drawn.place.position) - to_mug) > 0  # away from the mug
    assert in_place(apple, Tolerance()) is False and apple.step == 1
    assert not apple.overlaps
    # Without the shift, 3 cm into the mug: kept (7%, under the report share), and said so.
    into = table(obj("apple", touching - 0.02, -0.1), obj("orange", 0.15, 0.1), obj("mug", 0.0, -0.1))
    (kept,) = [m for m in plan(real, into, config=MatchConfig(order=OrderConfig(nudge_of_tolerance=0.0))).objects
               if m.word == "apple"]
    assert "7% of the smaller footprint on mug#0" in kept.overlaps and kept.step == 1, kept.overlaps
    far = table(obj("apple", mug.radius - 0.01, -0.1), obj("orange", 0.15, 0.1), obj("mug", 0.0, -0.1))
    (u,) = plan(real, far).unmatched  # half into the mug: no shift within the tolerance clears it
    assert (u.word, u.reason) == ("apple", PLACE_TAKEN)


def test_every_shift_of_a_footprint_counts_what_it_lands_on_as_cell_by_cell():
    # The shift search counts every shift at once by FFT correlation; it must equal counting set by set.
    rng = np.random.default_rng(3)
    cells = lambda n, at: np.unique(rng.integers(-6, 7, (n, 2)) + at, axis=0)  # noqa: E731
    as_keys = lambda ij: np.unique(ij[:, 0] * _SCALE + ij[:, 1])  # noqa: E731
    mover, other = as_keys(cells(60, (-400, 1000))), as_keys(cells(80, (-392, 1003)))
    shifts = _Shifts(mover, reach=8)
    counted, grown = shifts.count(shifts.image(other)), shifts.count(shifts.image(other, grow=2))
    near = _grown(other, 2 * QUANTUM_M)
    for dx, dy in zip(shifts.dx.ravel(), shifts.dy.ravel(), strict=True):
        moved = mover + dx * _SCALE + dy
        assert counted[dx + 8, dy + 8] == len(np.intersect1d(moved, other)), (dx, dy)
        assert grown[dx + 8, dy + 8] == len(np.intersect1d(moved, near)), (dx, dy)
    ok = counted == 0
    assert ok.any() and not ok.all()
    dx, dy = shifts.nearest(ok, 8)
    assert ok[dx + 8, dy + 8] and math.hypot(dx, dy) == min(
        math.hypot(a, b) for a, b in zip(shifts.dx[ok], shifts.dy[ok], strict=True) if (a, b) != (0, 0))


def test_fruit_on_a_plate_moves_first_or_rides_along():
    plate = obj("plate", -0.08, 0.0)
    on_plate = obj("apple", -0.08, 0.0, lift=plate.top)
    real = table(plate, on_plate, obj("orange", 0.15, 0.1))
    goal = table(obj("plate", 0.1, -0.12), obj("apple", -0.18, 0.15), obj("orange", 0.15, 0.1))
    res = plan(real, goal)
    assert [m.word for m in res.objects if m.step] == ["apple", "plate"]  # the apple comes off first
    stays = table(obj("plate", 0.1, -0.12), obj("apple", -0.08, 0.0), obj("orange", 0.15, 0.1))
    carried = plan(real, stays)  # the apple's goal is where it is: the plate's move carries it
    (mover,) = [m for m in carried.objects if m.step]
    assert mover.word == "plate" and mover.carries == [("apple", 0)]


def test_a_place_on_a_plate_is_the_goal_putting_it_there_and_the_plate_goes_first():
    real = table(obj("plate", 0.1, 0.1), obj("apple", -0.15, -0.1))
    goal = table(obj("plate", -0.05, 0.05), obj("apple", -0.05, 0.05, lift=obj("plate", 0, 0).top))
    res = plan(real, goal)
    assert not res.unmatched
    assert steps(res) == [("plate", 1), ("apple", 2)]


def test_an_object_that_toppled_since_the_first_look_is_not_in_place():
    first = table(obj("mug", -0.1, 0.0), obj("apple", 0.12, 0.05))
    goal = table(obj("mug", -0.1, 0.0), obj("apple", 0.12, 0.05))
    look1 = plan(first, goal)
    assert all(in_place(m, Tolerance()) for m in look1.objects)
    lying = obj("mug", -0.1, 0.0)  # the mug on its side: its top 8 cm up where it was 9, its footprint longer
    lying = replace(lying, primitives=(Primitive("box", (0.0, 0.0, 0.04), (0.09, 0.08, 0.08), lying.colour),))
    look2 = plan(table(lying, obj("apple", 0.12, 0.05)), goal, track=look1.track)
    mug = next(m for m in look2.objects if m.word == "mug")
    assert not mug.disturbed  # a centimetre lower is within what a reading varies by
    tall = replace(lying, primitives=(Primitive("box", (0.0, 0.0, 0.065), (0.05, 0.05, 0.13), lying.colour),))
    look3 = plan(table(tall, obj("apple", 0.12, 0.05)), goal, track=look1.track)
    mug = next(m for m in look3.objects if m.word == "mug")
    assert "tipped over or rests on another object" in mug.disturbed and "9.0 cm when first seen" in mug.disturbed
    assert not in_place(mug, Tolerance()) and in_place(next(m for m in look3.objects if m.word == "apple"),
                                                       Tolerance())
    plate = obj("plate", 0.12, 0.05)  # the apple on a plate: its rise is the plate, which the goal may want
    look4 = plan(table(obj("mug", -0.1, 0.0), plate, obj("apple", 0.12, 0.05, lift=plate.top)),
                 table(obj("mug", -0.1, 0.0), plate, obj("apple", 0.12, 0.05, lift=plate.top)), track=look1.track)
    assert not next(m for m in look4.objects if m.word == "apple").disturbed


def test_a_word_whose_only_region_is_another_objects_is_not_seen():
    real = table(obj("apple", -0.1, 0.0), obj("orange", 0.1, 0.0))
    goal = table(obj("apple", -0.1, 0.1), obj("orange", 0.1, 0.1))
    reps_r = oracle(real)
    reps_r["apple"] = {k: v.copy() for k, v in reps_r["orange"].items()}  # the apple fell away; its word sits
    res = match(oracle(goal), reps_r, mode="3dof", real_depth=real.depth, intrinsics=real.intrinsics)
    reasons = {(u.word, u.reason) for u in res.unmatched}
    assert ("apple", SHARED_PICK) in reasons and ("apple", NOT_SEEN) in reasons
    assert not is_done([True] * len(res.objects), [u.reason for u in res.unmatched])


@pytest.mark.parametrize("mode", ["3dof", "6dof"])
def test_every_plan_numbers_its_moves_in_the_order_it_lists_them(mode):
    from paca.scenes.world import world_pair

    for seed in range(4):
        real, goal = world_pair(["apple", "orange", "plate"], mode, seed, size=128)
        goal_depth = goal.depth_clean if mode == "6dof" else None
        res = match(oracle(goal), oracle(real), mode=mode, real_depth=real.depth, goal_depth=goal_depth,
                    goal_depth_kind="metric", intrinsics=real.intrinsics)
        moving = [m.step for m in res.objects if m.step]
        assert moving == list(range(1, len(moving) + 1))
        assert all(m.step == 0 for m in res.objects[len(moving):])
        for m in res.objects:  # steps travel in every view
            assert m.to_dict()["step"] == m.step and m.to_dict()["staged"] == m.staged


def test_a_cycle_no_free_spot_breaks_is_broken_by_staging_another_of_its_objects():
    """The plate waits for the apple on it, the apple for the orange's spot, the orange for the plate's. Sent
    to a free spot, the plate still carries the apple, so the cycle stands: the matcher staged it again and
    again, past every deadline. Another of the cycle goes to a free spot instead, and the plate, staged first
    in vain, goes straight to its goal: four moves that leave every object at its goal."""
    plate = obj("plate", 0.0, 0.0)
    height = max(p.centre[2] + p.size[2] / 2 for p in plate.primitives)
    real = table(plate, obj("apple", 0.0, 0.0, lift=height), obj("orange", 0.16, 0.0))
    goal = table(obj("plate", -0.16, 0.14), obj("apple", 0.16, 0.0), obj("orange", 0.0, 0.0))
    res = plan(real, goal)
    moving = sorted((m for m in res.objects if m.step), key=lambda m: m.step)
    assert not [u for u in res.unmatched if u.reason == PLACE_TAKEN]
    assert len(moving) == 4 and [m.word for m in moving if m.staged] == ["orange"]
    assert [m.word for m in moving].index("apple") < [m.word for m in moving].index("plate")  # off it first
    assert [m.word for m in moving][-1] == "orange"  # on from its free spot once the plate has left
    for o, end in zip(real.objects, ends(res, real), strict=True):
        aim = next(g for g in goal.objects if g.word == o.word)
        assert math.hypot(end[0] - aim.x, end[1] - aim.y) < 0.01, o.word


def test_an_object_standing_where_the_plate_goes_and_going_onto_it_steps_aside_and_comes_back_on_it():
    """The plate waits for the apple standing at its goal, the apple for the plate it goes onto: the apple
    goes to a free spot, the plate to its goal, the apple on from its spot onto the plate, in one plan."""
    plate = obj("plate", 0.0, 0.0)
    height = max(p.centre[2] + p.size[2] / 2 for p in plate.primitives)
    real = table(plate, obj("apple", 0.17, 0.06))  # on the plate's goal, 6 cm off its own
    goal = table(obj("plate", 0.17, 0.0), obj("apple", 0.17, 0.0, lift=height))
    res = plan(real, goal)
    moving = [m for m in res.objects if m.step]
    assert not res.unmatched
    assert [(m.word, m.staged) for m in moving] == [("apple", True), ("plate", False), ("apple", False)]
    for o, end in zip(real.objects, ends(res, real), strict=True):
        assert math.hypot(end[0] - 0.17, end[1]) < 0.01, o.word


def test_a_place_at_the_table_edge_is_shifted_in_or_reported():
    """Seen obliquely (the toy world's 6-DoF table, 0.5 m deep, its side edges in view), a goal mug drawn at
    the edge: its place is shifted in within the tolerance until its centre is about 3 cm from the edge, or
    reported off_table, never set down hanging over it (a mug 1.3 cm in fell off the physics arm's table)."""
    def oblique(*objects: SceneObject):
        return render_scene([replace(o, instance=0) for o in objects], world_camera("6dof", 256),
                            table_size=world_table("6dof"))

    real = oblique(obj("mug", -0.1, 0.0), obj("apple", 0.1, -0.1))
    edge = world_table("6dof")[1] / 2

    def mug_end(goal_y: float, **kw) -> tuple[float, list]:
        goal = oblique(obj("mug", 0.0, goal_y), obj("apple", 0.1, -0.1))
        res = match(oracle(goal), oracle(real), mode="6dof", real_depth=real.depth,
                    goal_depth=relative_depth(goal.depth_clean), intrinsics=real.intrinsics, **kw)
        return float(ends(res, real)[0][1]), [u for u in res.unmatched if u.word == "mug"]

    off = MatchConfig(order=OrderConfig(edge_margin_m=0.0))
    # its centre 1.5 cm in from the edge: placed there without the rule, with it shifted in until no more than
    # 5% of the 3.5 cm around its centre lies past the edge (about 3 cm in)
    y, _ = mug_end(0.235, config=off)
    assert y == pytest.approx(0.235, abs=0.003)
    y, unmatched = mug_end(0.235)
    assert not unmatched and 0.026 <= edge - y <= 0.036
    # a mug 4 cm in is left where the goal puts it
    y, unmatched = mug_end(0.21)
    assert not unmatched and y == pytest.approx(0.21, abs=0.003)
    # the same 1.5 cm in with a 5 mm tolerance: no shift brings it in, so it stays where it stands, reported
    y, unmatched = mug_end(0.235, tolerance=Tolerance(translation_m=0.005))
    assert y == pytest.approx(0.0, abs=1e-6) and [u.reason for u in unmatched] == [OFF_TABLE]
    assert "the table's edge" in unmatched[0].detail
    # its centre past the edge: planned there without the rule, reported with it
    y, _ = mug_end(0.26, config=off)
    assert y > edge
    y, unmatched = mug_end(0.26)
    assert y == pytest.approx(0.0, abs=1e-6) and [u.reason for u in unmatched] == [OFF_TABLE]
