"""The matcher as a real uvicorn server: both modes over HTTP, and every bad input's 422."""

import math
import time

import httpx
import numpy as np
import pytest

from paca import codec, deadline
from paca.matching import match
from paca.scenes import make_goal_pair, oblique_camera, top_down_camera
from services.matcher.app import create_app
from services.matcher.settings import MatcherSettings
from tests.conftest import live_server
from tests.test_matching import oracle, relative_depth


def wire(reps: dict) -> dict:
    return {w: {"region": codec.encode_mask(r["region"]), "core": codec.encode_mask(r["core"])}
            for w, r in reps.items()}


def intrinsics(scene) -> dict:
    fx, fy, cx, cy = scene.intrinsics
    return dict(fx=fx, fy=fy, cx=cx, cy=cy)


@pytest.fixture(scope="module")
def url():
    with live_server(create_app(MatcherSettings())) as u:
        yield u


@pytest.fixture(scope="module")
def topdown():
    return make_goal_pair(["apple", "fork", "plate"], camera=top_down_camera(128), seed=3)


@pytest.fixture(scope="module")
def oblique():
    cam = oblique_camera(256, tilt_deg=40, distance=0.45)
    return make_goal_pair(["fork", "book", "apple"], camera=cam, seed=8, noise=True, min_visible=0.98)


def test_3dof_in_metres_recovers_the_moves(url, topdown):
    real, goal, truth = topdown
    body = dict(mode="3dof", intrinsics=intrinsics(real),
                real=dict(objects=wire(oracle(real)), depth=codec.encode_depth_mm(real.depth)),
                goal=dict(objects=wire(oracle(goal))))
    r = httpx.post(url + "/v1/match", json=body, timeout=60)
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["unmatched"] == [] and len(out["objects"]) == 3
    for m in out["objects"]:
        gt = next(t for t in truth if t.word == m["word"])
        assert m["units"] == "m"
        pick = np.array([*m["pick"]["position"], 1.0])
        expected = (gt.camera_transform @ pick)[:3]
        assert np.linalg.norm(np.array(m["place"]["position"]) - expected) < 0.01, (m["word"], expected)
        assert math.hypot(m["delta"]["x"], m["delta"]["y"], m["delta"]["z"]) == pytest.approx(
            float(np.linalg.norm(np.array(m["place"]["position"]) - pick[:3])), abs=1e-6)  # the pick point moved
        q = np.array(m["pick"]["orientation"])
        assert np.linalg.norm(q) == pytest.approx(1.0) and np.array(m["transform"]).shape == (4, 4)


def test_6dof_aligns_depth_and_answers_every_field(url, oblique):
    real, goal, _ = oblique
    goal_rel = relative_depth(goal.depth_clean)
    body = dict(mode="6dof", intrinsics=intrinsics(real),
                real=dict(objects=wire(oracle(real)), depth=codec.encode_depth_mm(real.depth)),
                goal=dict(objects=wire(oracle(goal)), depth=codec.encode_map(goal_rel), depth_kind="relative"))
    r = httpx.post(url + "/v1/match", json=body, timeout=60)
    assert r.status_code == 200, r.text
    out = r.json()
    valid = goal.depth_clean > 0
    assert out["depth_alignment"]["scale"] == pytest.approx(float(np.ptp(goal.depth_clean[valid])), rel=0.02)
    assert {m["word"] for m in out["objects"]} == {"fork", "book", "apple"}
    for m in out["objects"]:
        assert set(m) >= {"word", "instance", "pick", "place", "transform", "delta", "fitness", "rmse"}
        assert set(m["delta"]) == {"x", "y", "z", "theta"}
        assert len(m["pick"]["position"]) == 3 and len(m["place"]["orientation"]) == 4
        assert 0 < m["fitness"] <= 1


def test_word_on_one_side_is_unmatched_not_an_error(url, topdown):
    real, goal, _ = topdown
    g = oracle(goal)
    del g["fork"]
    r = httpx.post(url + "/v1/match", json=dict(real=dict(objects=wire(oracle(real))), goal=dict(objects=wire(g))))
    assert r.status_code == 200, r.text
    assert [(u["word"], u["reason"]) for u in r.json()["unmatched"]] == [("fork", "word_not_in_goal")]


def _base(real, goal) -> dict:
    return dict(mode="6dof", intrinsics=intrinsics(real),
                real=dict(objects=wire(oracle(real)), depth=codec.encode_depth_mm(real.depth)),
                goal=dict(objects=wire(oracle(goal)), depth=codec.encode_map(relative_depth(goal.depth_clean))))


@pytest.mark.parametrize(
    ("mutate", "loc"),
    [
        (lambda b: b["goal"]["objects"].update(apple={"region": codec.encode_mask(np.ones((10, 10), bool))}),
         ["goal", "objects", "apple", "region"]),
        (lambda b: b["real"]["objects"]["book"].update(region="%%%"), ["real", "objects", "book", "region"]),
        (lambda b: b["real"].update(depth=codec.encode_u16(np.zeros((256, 256)))), ["real", "depth"]),
        (lambda b: b["real"].update(depth=None), ["real", "depth"]),
        (lambda b: b["intrinsics"].update(fx=0), ["intrinsics", "fx"]),
        (lambda b: b["intrinsics"].update(fy=-300), ["intrinsics", "fy"]),
        (lambda b: b["intrinsics"].update(fx=5e-324), ["intrinsics", "fx"]),  # was a 500: points at infinity
        (lambda b: b["intrinsics"].update(cx=1e308), ["intrinsics", "cx"]),
        (lambda b: b.update(intrinsics=None), ["intrinsics"]),
        (lambda b: b.update(mode="9dof"), ["mode"]),
        (lambda b: b["goal"].update(depth_kind="absolute"), ["goal", "depth_kind"]),
        (lambda b: (b["real"].update(objects={}), b["goal"].update(objects={})), ["real", "objects"]),
        (lambda b: b.pop("real"), ["real"]),
        (lambda b: b.update(region_scale=0), ["region_scale"]),
        (lambda b: b.update(region_scale=1e5), ["region_scale"]),
        (lambda b: b.update(region_scale="fine"), ["region_scale"]),
    ],
)
def test_bad_input_is_422_naming_the_field(url, oblique, mutate, loc):
    body = _base(*oblique[:2])
    mutate(body)
    r = httpx.post(url + "/v1/match", json=body, timeout=60)
    assert r.status_code == 422, r.text
    assert any(d["loc"][1:] == loc for d in r.json()["detail"]), r.json()


def test_empty_request_is_422(url):
    r = httpx.post(url + "/v1/match", json={})
    assert r.status_code == 422
    assert {tuple(d["loc"]) for d in r.json()["detail"]} == {("body", "real"), ("body", "goal")}
    assert httpx.get(url + "/readyz").status_code == 200


@pytest.mark.parametrize("value", ["0.0001", "later"])
def test_the_callers_budget_bounds_the_match(url, oblique, value):
    """x-paca-timeout-s: the matcher works to its caller's budget when that is shorter, and refuses a bad one."""
    r = httpx.post(url + "/v1/match", json=_base(*oblique[:2]), headers={"x-paca-timeout-s": value}, timeout=60)
    if value == "later":
        assert r.status_code == 400 and "x-paca-timeout-s" in r.json()["detail"], r.text
    else:
        assert r.status_code == 504 and "0.0001 s deadline" in r.json()["detail"], r.text


def test_a_match_under_a_passed_deadline_stops_before_its_first_fit(oblique):
    real, goal, _ = oblique
    args = dict(mode="6dof", real_depth=real.depth, goal_depth=relative_depth(goal.depth_clean),
                goal_depth_kind="relative", intrinsics=real.intrinsics)
    with deadline.scope(time.monotonic() - 1.0), pytest.raises(deadline.DeadlineExceeded):
        match(oracle(goal), oracle(real), **args)
    assert len(match(oracle(goal), oracle(real), **args).objects) == 3  # outside a scope it runs to its end


def test_a_match_its_caller_stopped_waiting_for_frees_the_matchers_slot():
    """One slot: a match answered 504 at its caller's deadline stops at its next step. Had it run on to its
    end, a quick match sent after the 504 would wait for the slot for most of the slow one's whole time,
    longer than its own deadline of half that time."""
    cam = oblique_camera(512, tilt_deg=40, distance=0.45)
    slow = _base(*make_goal_pair(["fork", "book", "apple"], camera=cam, seed=8, noise=True, min_visible=0.98)[:2])
    real, goal, _ = make_goal_pair(["apple", "plate"], camera=top_down_camera(64), seed=3)
    quick = dict(mode="3dof", real=dict(objects=wire(oracle(real))), goal=dict(objects=wire(oracle(goal))))
    with live_server(create_app(MatcherSettings(max_concurrency=1))) as u:
        t0 = time.perf_counter()
        assert httpx.post(u + "/v1/match", json=slow, timeout=120).status_code == 200
        whole = time.perf_counter() - t0
        assert whole > 1.0  # the premise: the slow match is slow next to the quick one (tens of ms)
        r = httpx.post(u + "/v1/match", json=slow, headers={"x-paca-timeout-s": "0.2"}, timeout=60)
        assert r.status_code == 504 and "matcher" in r.text, r.text
        r = httpx.post(u + "/v1/match", json=quick, headers={"x-paca-timeout-s": f"{whole / 2:.2f}"}, timeout=60)
        assert r.status_code == 200, r.text
        assert len(r.json()["objects"]) == 2
