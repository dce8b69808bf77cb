"""Following real instances across the looks of one task (paca.matching.track)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from paca.errors import InputError
from paca.matching import NOT_SEEN, SPLIT_INSTANCE, Tracks, check_moved, check_words, match
from paca.rearrange import Tolerance, is_done, within_tolerance

H = W = 64


def _disc(cx: float, cy: float, r: float = 5.0) -> np.ndarray:
    vv, uu = np.mgrid[:H, :W]
    return (uu - cx) ** 2 + (vv - cy) ** 2 <= r * r


def _bar(cx: float, cy: float, length: int = 16, width: int = 4) -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[int(cy) - width // 2:int(cy) + width // 2, int(cx) - length // 2:int(cx) + length // 2] = True
    return m


def _rep(*masks: np.ndarray) -> dict:
    region = np.any(masks, axis=0)
    return {"region": region, "core": np.zeros_like(region)}


def _done(res) -> bool:
    flags = [within_tolerance(m.delta, m.units, Tolerance(), m.symmetry) for m in res.objects]
    return is_done(flags, [u.reason for u in res.unmatched])


def test_ids_follow_objects_the_robot_moved() -> None:
    """Two apples swap image order when moved to their goals; each keeps its id, found where its plan put it."""
    goal = {"apple": _rep(_disc(12, 56), _disc(52, 6))}
    first = match(goal, {"apple": _rep(_disc(12, 12), _disc(52, 40))})
    assert first.track is not None and first.track.looks == 1
    placed = {m.instance: m.place_pixel for m in first.objects}
    assert sorted(placed) == [0, 1]
    moved = {("apple", 0), ("apple", 1)}
    again = match(goal, {"apple": _rep(_disc(12, 56), _disc(52, 6))}, track=first.track, moved=moved)
    for m in again.objects:
        assert math.dist(m.pick_pixel, placed[m.instance]) < 1.0, (m.instance, m.pick_pixel, placed)
    # Without the track the matcher numbers them in image order: the ids swap.
    fresh = match(goal, {"apple": _rep(_disc(12, 56), _disc(52, 6))})
    assert {m.instance: m.pick_pixel for m in fresh.objects} != {m.instance: m.pick_pixel for m in again.objects}
    assert again.track.looks == 2 and {t.id for t in again.track.objects} == {0, 1}


def test_a_new_instance_gets_an_unused_id_and_a_vanished_one_keeps_its_own() -> None:
    goal = {"apple": _rep(_disc(20, 20), _disc(44, 44))}
    first = match(goal, {"apple": _rep(_disc(20, 20), _disc(44, 44))})
    # The first apple is hidden for a look; a third appears far from both.
    second = match(goal, {"apple": _rep(_disc(44, 44), _disc(10, 54))}, track=first.track, moved=set())
    ids = {round(i.centroid[0]): i.index for i in second.instances["real"]["apple"]}
    assert ids[44] == 1 and ids[10] == 2
    third = match(goal, {"apple": _rep(_disc(20, 20), _disc(44, 44), _disc(10, 54))}, track=second.track,
                  moved=set())
    ids = {round(i.centroid[0]): i.index for i in third.instances["real"]["apple"]}
    assert ids == {20: 0, 44: 1, 10: 2}


def test_an_object_gone_from_view_keeps_the_task_from_done_while_its_track_is_kept() -> None:
    """Two apples, both set at their goals; one rolls off the table. Read afresh, the apple left takes its
    goal and the other goal apple reads as one drawn twice (no_real_instance, which does not block): done.
    The track knows there were two: the gone one is not_seen, by its number, and the plan is not done."""
    goal = {"apple": _rep(_disc(14, 14), _disc(48, 48))}
    first = match(goal, {"apple": _rep(_disc(14, 14), _disc(48, 48))})
    assert _done(first)
    gone = next(m.instance for m in first.objects if math.dist(m.pick_pixel, (48, 48)) < 1.0)
    left = {"apple": _rep(_disc(14, 14))}
    assert _done(match(goal, left))
    second = match(goal, left, track=first.track, moved=set())
    lost = [u for u in second.unmatched if u.reason == NOT_SEEN]
    assert [(u.word, u.instance) for u in lost] == [("apple", gone)] and f"apple#{gone}" in lost[0].detail
    assert not _done(second)
    third = match(goal, left, track=second.track, moved=set())  # still kept: still missing
    assert [(u.word, u.instance) for u in third.unmatched if u.reason == NOT_SEEN] == [("apple", gone)]
    # Back in view where it was, it keeps its number and the task is done again.
    back = match(goal, {"apple": _rep(_disc(14, 14), _disc(48, 48))}, track=third.track, moved=set())
    assert _done(back) and {m.instance for m in back.objects} == {0, 1}


def test_an_object_set_down_far_from_its_place_is_not_read_as_gone() -> None:
    """An apple the plan moved lands 40 px from its place, past the track's gate: a region new to the task
    appears as the tracked one goes. One new region for one missing object: nothing is not_seen."""
    goal = {"apple": _rep(_disc(14, 14), _disc(48, 48))}
    first = match(goal, {"apple": _rep(_disc(14, 14), _disc(20, 48))})
    moved = next(m.instance for m in first.objects if math.dist(m.pick_pixel, (20, 48)) < 1.0)
    again = match(goal, {"apple": _rep(_disc(14, 14), _disc(50, 8))}, track=first.track, moved={("apple", moved)})
    assert NOT_SEEN not in [u.reason for u in again.unmatched]
    assert sorted(i.index for i in again.instances["real"]["apple"]) == [0, 2]


def test_a_piece_split_off_an_object_in_place_does_not_block_done() -> None:
    goal = {"apple": _rep(_disc(30, 30))}
    first = match(goal, {"apple": _rep(_disc(30, 30))})
    assert _done(first)
    piece = np.zeros((H, W), bool)
    piece[26:32, 37:42] = True  # 30 px, two pixels right of the apple's edge
    plain = match(goal, {"apple": _rep(_disc(30, 30), piece)})
    assert not _done(plain)  # a second apple with no place in the goal
    again = match(goal, {"apple": _rep(_disc(30, 30), piece)}, track=first.track, moved=set())
    split = [u for u in again.unmatched if u.reason == SPLIT_INSTANCE]
    assert [(u.word, u.instance) for u in split] == [("apple", 1)] and "apple#0" in split[0].detail
    assert _done(again)
    # It stays a piece while it lasts; a new one far from any apple in place is an object.
    third = match(goal, {"apple": _rep(_disc(30, 30), piece)}, track=again.track, moved=set())
    assert [u.reason for u in third.unmatched] == [SPLIT_INSTANCE]
    # A piece that merges back into its apple was no object: its going is not an object gone.
    merged = match(goal, {"apple": _rep(_disc(30, 30))}, track=third.track, moved=set())
    assert merged.unmatched == [] and _done(merged)
    far = match(goal, {"apple": _rep(_disc(30, 30), _disc(8, 56, 3))}, track=first.track, moved=set())
    assert [u.reason for u in far.unmatched] == ["no_goal_instance"]


def test_a_new_piece_next_to_an_object_not_in_place_is_not_a_split() -> None:
    goal = {"apple": _rep(_disc(44, 30))}
    first = match(goal, {"apple": _rep(_disc(20, 30))})
    assert not _done(first)
    piece = np.zeros((H, W), bool)
    piece[26:32, 27:32] = True
    again = match(goal, {"apple": _rep(_disc(20, 30), piece)}, track=first.track, moved=set())
    assert SPLIT_INSTANCE not in [u.reason for u in again.unmatched]


@pytest.mark.parametrize("moved", [set(), None])
def test_readings_of_a_still_object_are_averaged(moved) -> None:
    """A bar read 2 px to either side of where it stands, look after look: its move is the readings' mean."""
    goal = {"pen": _rep(_bar(40, 32))}
    raw, looks, track = [], [], None
    for offset in (2, -2, 2, -2):  # the readings alternate; the robot says it moved nothing
        single = match(goal, {"pen": _rep(_bar(20 + offset, 32))})
        raw.append(single.objects[0].delta["x"])
        res = match(goal, {"pen": _rep(_bar(20 + offset, 32))}, track=track,
                    moved=moved if track is not None else None)
        track = res.track
        looks.append(res.objects[0])
    assert [m.readings for m in looks] == [1, 2, 3, 4]
    for n, m in enumerate(looks, start=1):
        assert m.delta["x"] == pytest.approx(np.mean(raw[:n]), abs=1e-9)
        assert m.delta["y"] == pytest.approx(0.0, abs=1e-9)
        # The averaged transform still takes the pick to the place.
        moved_pick = m.transform @ np.append(m.pick.position, 1.0)
        assert np.allclose(moved_pick[:3], m.place.position, atol=1e-9)
    assert looks[-1].delta["x"] == pytest.approx(20.0, abs=0.5)
    assert abs(raw[0] - raw[1]) > 3.0


def test_a_moved_object_starts_its_readings_again() -> None:
    goal = {"pen": _rep(_bar(40, 32))}
    first = match(goal, {"pen": _rep(_bar(20, 32))})
    said = match(goal, {"pen": _rep(_bar(21, 32))}, track=first.track, moved={("pen", 0)})
    assert said.objects[0].readings == 1
    # Said still, but read 32 px away (past 4 tolerances): it was moved after all (someone else did it).
    jumped = match(goal, {"pen": _rep(_bar(52, 32))}, track=first.track, moved=set())
    assert jumped.objects[0].readings == 1 and jumped.objects[0].delta["x"] == pytest.approx(-12.0, abs=0.5)
    # No word from the robot: the plan had it to move, and it read 20 px away: moved.
    unknown = match(goal, {"pen": _rep(_bar(41, 32))}, track=first.track)
    assert unknown.objects[0].readings == 1


def test_pixel_deltas_are_right_handed() -> None:
    """x right, y up the image, theta counter-clockwise as the camera sees it (about the normal towards it)."""
    goal = {"pen": _rep(_bar(40, 20))}
    m = match(goal, {"pen": _rep(_bar(20, 40))}).objects[0]
    assert m.delta["x"] == pytest.approx(20.0, abs=0.5)
    assert m.delta["y"] == pytest.approx(20.0, abs=0.5)  # the goal is 20 px up the image
    up = np.zeros((H, W), bool)
    up[24:40, 30:34] = True  # the bar stood up: a quarter turn
    turned = match({"pen": _rep(up)}, {"pen": _rep(_bar(32, 32))}).objects[0]
    assert abs(abs(turned.delta["theta"]) - math.pi / 2) < 0.1


def test_tracks_read_back_and_refuse_what_is_not_one() -> None:
    res = match({"apple": _rep(_disc(30, 30))}, {"apple": _rep(_disc(20, 20))})
    data = res.track.to_dict()
    assert Tracks.from_dict(data) == res.track
    bad = [
        ({**data, "looks": 0}, "track.looks"),
        ({**data, "objects": [{**data["objects"][0], "pixel": [1.0]}]}, "track.objects.0.pixel"),
        ({**data, "objects": [{**data["objects"][0], "pick": [0, 0, float("nan")]}]}, "track.objects.0.pick"),
        ({**data, "objects": [{**data["objects"][0], "id": -1}]}, "track.objects.0.id"),
        ({**data, "objects": [{**data["objects"][0], "id": 2**40}]}, "track.objects.0.id"),
        ({**data, "looks": 2**40}, "track.looks"),
        ({**data, "objects": [{**data["objects"][0], "pick": [1e300, 0, 0]}]}, "track.objects.0.pick"),
        ({**data, "objects": [{**data["objects"][0], "units": "ft"}]}, "track.objects.0.units"),
        ({**data, "objects": [{**data["objects"][0], "seen": 5}]}, "track.objects.0.seen"),
        ({**data, "objects": data["objects"] * 2}, "track.objects"),
    ]
    for value, field in bad:
        with pytest.raises(InputError) as info:
            Tracks.from_dict(value)
        assert info.value.field == field
    with pytest.raises(InputError) as info:
        check_moved([{"word": "apple", "instance": 3}], res.track)
    assert info.value.field == "moved.0" and "apple#3" in info.value.message
    with pytest.raises(InputError) as info:
        check_moved([], None)
    assert info.value.field == "moved"
    with pytest.raises(InputError) as info:
        check_words(res.track, ["pear"])
    assert info.value.field == "track.objects.0.word"


def test_a_shared_pick_names_the_entry_by_its_tracked_number() -> None:
    """Two apples swap image order between looks, and the attention of one of two oranges sits on an apple:
    the entry reported shared_pick names the one that moves the object by the number the plan gives it."""
    goal = {"apple": _rep(_disc(12, 56), _disc(52, 6)), "orange": _rep(_disc(30, 30), _disc(40, 20))}
    first = match(goal, {"apple": _rep(_disc(12, 12), _disc(52, 40)), "orange": _rep(_disc(30, 30), _disc(40, 20))})
    real = {"apple": _rep(_disc(12, 56), _disc(52, 6)), "orange": _rep(_disc(30, 30), _disc(52, 7, 4))}
    again = match(goal, real, track=first.track, moved={("apple", 0), ("apple", 1)})
    (shared,) = [u for u in again.unmatched if u.reason == "shared_pick"]
    named = shared.detail.split("lies on ")[1].split(",")[0]
    assert named in {f"{m.word}#{m.instance}" for m in again.objects}, (named, again.objects)
    moved_apple = next(m for m in again.objects if m.word == "apple" and math.dist(m.pick_pixel, (52, 6)) < 1.5)
    assert shared.word == "orange" and named == f"apple#{moved_apple.instance}", (shared, named)


def test_a_pairing_stands_when_look_alike_apples_read_larger_or_smaller_the_next_look() -> None:
    """The goal wants a small apple low left and a larger one up right. The small one is moved to its
    place and reads larger there (r 6.5 against 5), the other, not moved yet, smaller: paired afresh by
    size the two would swap places; with the task's track the placed apple keeps its place."""
    goal = {"apple": _rep(_disc(12, 52, 5.0), _disc(52, 10, 6.0))}
    first = match(goal, {"apple": _rep(_disc(12, 14, 5.0), _disc(50, 40, 6.0))})
    small = next(m for m in first.objects if math.dist(m.pick_pixel, (12, 14)) < 1.0)
    assert math.dist(small.place_pixel, (12, 52)) < 1.0  # size pairs them on the first look
    real = {"apple": _rep(_disc(12, 52, 6.5), _disc(50, 40, 5.0))}
    again = match(goal, real, track=first.track, moved={("apple", small.instance)})
    placed = next(m for m in again.objects if math.dist(m.pick_pixel, (12, 52)) < 1.0)
    other = next(m for m in again.objects if math.dist(m.pick_pixel, (50, 40)) < 1.0)
    assert placed.instance == small.instance and math.dist(placed.place_pixel, (12, 52)) < 1.0
    assert math.dist(other.place_pixel, (52, 10)) < 1.0
    fresh = match(goal, real)  # without the track, size alone swaps them
    swapped = next(m for m in fresh.objects if math.dist(m.pick_pixel, (12, 52)) < 1.0)
    assert math.dist(swapped.place_pixel, (52, 10)) < 1.0


def test_a_pairing_gives_way_where_the_shapes_now_differ_by_more_than_the_bonus() -> None:
    """Read at 8 px across where the first look saw 3 (an area ratio of 7), the placed instance is no longer
    what the first look paired: the kept pairing is a preference, not a lock."""
    goal = {"apple": _rep(_disc(12, 52, 3.0), _disc(52, 10, 8.0))}
    first = match(goal, {"apple": _rep(_disc(12, 14, 3.0), _disc(50, 40, 8.0))})
    small = next(m for m in first.objects if math.dist(m.pick_pixel, (12, 14)) < 1.0)
    real = {"apple": _rep(_disc(12, 52, 8.0), _disc(50, 40, 3.0))}
    again = match(goal, real, track=first.track, moved={("apple", small.instance)})
    placed = next(m for m in again.objects if math.dist(m.pick_pixel, (12, 52)) < 1.0)
    assert math.dist(placed.place_pixel, (52, 10)) < 1.0
