import math
from types import SimpleNamespace

import pytest

from paca.errors import InputError
from paca.matching import DEPTH_MISSING, NO_GOAL_INSTANCE, NO_REAL_INSTANCE, OFF_TABLE, Unmatched
from paca.rearrange import MATCH_REFUSED, Tolerance, goal_score, is_done, rearrange, refused, within_tolerance
from paca.scenes import make_scene, top_down_camera


def test_in_process_plan_and_reobservation(tiny):
    scene = make_scene(["apple", "orange", "plate"], camera=top_down_camera(64), seed=2)
    first = rearrange(tiny, "apple, orange, plate", scene.rgb, depth=scene.depth, intrinsics=scene.intrinsics,
                      steps=4)
    words = {m.word for m in first.match.objects} | {u.word for u in first.match.unmatched}
    assert words == {"apple", "orange", "plate"}
    assert all(u.reason != MATCH_REFUSED or u.detail for u in first.match.unmatched)
    again = rearrange(tiny, "apple, orange, plate", scene.rgb, depth=scene.depth, intrinsics=scene.intrinsics,
                      steps=4, goal=first.goal)
    assert again.goal is first.goal and again.timings["generate"] < 0.01


def test_6dof_needs_depth_and_intrinsics_before_any_work(tiny):
    import pytest

    from paca.errors import InputError

    rgb = make_scene(["apple"], camera=top_down_camera(64), seed=0).rgb
    with pytest.raises(InputError) as err:
        rearrange(tiny, "apple", rgb, mode="6dof", steps=4)
    assert err.value.field == "depth"


def test_tolerance_and_done():
    tol = Tolerance(translation_m=0.02, translation_px=5, rotation_deg=10)
    assert within_tolerance({"x": 0.01, "y": 0.01, "z": 0.0, "theta": math.radians(9)}, "m", tol)
    assert not within_tolerance({"x": 0.015, "y": 0.015, "z": 0.0, "theta": 0.0}, "m", tol)  # 2.1 cm
    assert not within_tolerance({"x": 0.0, "y": 0.0, "z": 0.0, "theta": math.radians(11)}, "m", tol)
    assert within_tolerance({"x": 3.0, "y": 4.0, "theta": 0.0}, "px", tol)
    # The table-normal residual is the goal depth's error, not a move the robot can make.
    assert within_tolerance({"x": 0.01, "y": 0.0, "z": 0.05, "theta": 0.0}, "m", tol)
    assert not within_tolerance({"x": 0.021, "y": 0.0, "z": 0.0, "theta": 0.0}, "m", tol)
    assert is_done([True, True], []) and not is_done([True, False], [])
    assert not is_done([True], ["no_goal_instance"]) and not is_done([True], ["word_not_in_goal"])
    assert is_done([True], ["no_real_instance"])  # the goal drew one orange more than the table has
    assert not is_done([], [])


def test_goal_score_counts_what_the_goal_gets_wrong():
    """Real objects the goal gives no place count first; extra goal instances break ties; the real frame's
    own faults (no depth under an object) do not count against the goal."""
    u = [Unmatched("apple", "real", 0, OFF_TABLE), Unmatched("plate", "real", 0, NO_GOAL_INSTANCE),
         Unmatched("orange", "goal", 1, NO_REAL_INSTANCE), Unmatched("cup", "real", 0, DEPTH_MISSING)]
    assert goal_score(u, 4) == (2, 0, 1)
    assert goal_score(u[2:], 4) == (0, 0, 1) < goal_score(u[:1], 4) == (1, 0, 0)
    assert goal_score([], 4) == (0, 0, 0)
    assert goal_score(refused(["apple", "plate"], "3dof", "no table left").unmatched, 2) == (3, 0, 0)
    # A place kept a little on another object counts after a missing place, before an extra instance.
    leaning = [SimpleNamespace(overlaps="its place is 9% of the smaller footprint on plate#0"),
               SimpleNamespace(overlaps="")]
    assert goal_score(u[2:3], 4) < goal_score([], 4, leaning) == (0, 1, 0) < goal_score(u[:1], 4)


def test_a_new_goal_is_the_best_of_its_seeds(tiny):
    """With goal_attempts=3 the plan keeps the first seed's goal that places everything, else the best
    of the three, as each seed's goal alone scores it."""
    scene = make_scene(["apple", "orange", "plate"], camera=top_down_camera(64), seed=2)
    kw = dict(depth=scene.depth, intrinsics=scene.intrinsics, steps=4, seed=5)
    alone = [rearrange(tiny, "apple, orange, plate", scene.rgb, **(kw | {"seed": 5 + k}), goal_attempts=1)
             for k in range(3)]
    scores = [goal_score(p.match.unmatched, 3, p.match.objects) for p in alone]
    assert [p.goal.seed for p in alone] == [5, 6, 7]
    tried = next((k + 1 for k, s in enumerate(scores) if s == (0, 0, 0)), 3)
    best = min(range(tried), key=lambda k: scores[k])
    plan = rearrange(tiny, "apple, orange, plate", scene.rgb, **kw, goal_attempts=3)
    assert plan.goal.seed == 5 + best
    assert goal_score(plan.match.unmatched, 3, plan.match.objects) == scores[best]
    with pytest.raises(InputError) as err:
        rearrange(tiny, "apple", scene.rgb, goal_attempts=0)
    assert err.value.field == "goal_attempts"


def test_goal_search_keeps_the_first_best_goal_and_stops_at_a_perfect_one_or_the_limit():
    from paca.rearrange import GoalSearch

    def u(reason: str, side: str = "real") -> Unmatched:
        return Unmatched("apple", side, 0, reason)

    search = GoalSearch(seed=5, attempts=4, objects=2)
    assert search.next_seed == 5
    assert not search.offer(5, "a", [u(NO_GOAL_INSTANCE), u(OFF_TABLE)])  # (2, 0, 0): go on
    assert search.next_seed == 6 and search.best == "a"
    assert not search.offer(6, "b", [u(NO_GOAL_INSTANCE)])  # (1, 0, 0): better
    assert not search.offer(7, "c", [u(OFF_TABLE)])  # (1, 0, 0): as good, the first is kept
    assert search.best == "b" and search.best_score == (1, 0, 0)
    assert search.offer(8, "d", [u(NO_REAL_INSTANCE, "goal")])  # (0, 0, 1): better, and the fourth: stop
    assert search.best == "d" and search.generated == 4
    assert search.warnings[0] == ("goal from seed 5 leaves 2 object(s) without a place, sets 0 partly on another "
                                  "and draws 0 extra; generating one from seed 6")
    assert len(search.warnings) == 3  # none for the last goal: no other was generated after it
    done = GoalSearch(seed=2**63 - 1, attempts=3, objects=1)
    assert done.offer(done.next_seed, "x", []) and done.best == "x" and done.generated == 1
    wrapped = GoalSearch(seed=2**63 - 1, attempts=2, objects=1)
    wrapped.offer(wrapped.next_seed, "y", [u(NO_GOAL_INSTANCE)])
    assert wrapped.next_seed == 0  # seeds stay within the 63-bit range the APIs accept
    with pytest.raises(InputError):
        GoalSearch(seed=0, attempts=0, objects=1)
