import math

from paca.rearrange import MATCH_REFUSED, Tolerance, is_done, rearrange, within_tolerance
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
