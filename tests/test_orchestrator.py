"""The orchestrator in front of real generator, attention and matcher servers on loopback."""

import logging
import time

import httpx
import numpy as np
import pytest

from paca import codec
from paca.models import ModelSpec
from paca.rearrange import goal_score
from paca.scenes import make_scene, oblique_camera, top_down_camera
from proto.http import ObjectPlanOut, UnmatchedOut
from services.attention.app import create_app as attention_app
from services.attention.settings import AttentionSettings
from services.common.engine import Engine
from services.generator.app import create_app as generator_app
from services.generator.settings import GeneratorSettings
from services.matcher.app import create_app as matcher_app
from services.orchestrator.app import create_app as orchestrator_app
from services.orchestrator.settings import OrchestratorSettings
from tests.conftest import free_port, live_server

PROMPT = "apple, orange, plate"


ENGINE = Engine(ModelSpec(model="tiny", device="cpu"), queue_size=4)


@pytest.fixture(scope="module")
def services():
    with (live_server(generator_app(GeneratorSettings(device="cpu"), ENGINE)) as g,
          live_server(attention_app(AttentionSettings(device="cpu"), ENGINE)) as a,
          live_server(matcher_app()) as m):
        yield g, a, m


@pytest.fixture(scope="module")
def orch(services):
    g, a, m = services
    with live_server(orchestrator_app(OrchestratorSettings(generator_url=g, attention_url=a, matcher_url=m))) as o:
        yield o


def frame(mode: str = "3dof", size: int = 64) -> dict:
    cam = top_down_camera(size) if mode == "3dof" else oblique_camera(size, tilt_deg=45)
    scene = make_scene(["apple", "orange", "plate"], camera=cam, seed=1)
    fx, fy, cx, cy = scene.intrinsics
    return dict(color=codec.encode_rgb(scene.rgb), depth=codec.encode_depth_mm(scene.depth),
                intrinsics=dict(fx=fx, fy=fy, cx=cx, cy=cy))


@pytest.mark.parametrize("mode", ["3dof", "6dof"])
def test_plan_then_reobserve_against_the_kept_goal(orch, mode, caplog):
    caplog.set_level(logging.INFO, logger="paca.http")
    body = dict(prompt=PROMPT, mode=mode, steps=4, frame=frame(mode))
    r = httpx.post(orch + "/v1/rearrange", json=body, headers={"X-Request-ID": f"task-{mode}"}, timeout=120)
    assert r.status_code == 200, r.text
    plan = r.json()
    assert set(plan["timings"]) >= {"generate", "invert", "match", "total"}
    goal = plan["goal"]
    assert codec.decode_rgb(goal["image"]).shape == (64, 64, 3)
    assert set(goal["representations"]) == {"apple", "orange", "plate"}
    assert (goal["depth"] is not None) == (mode == "6dof")
    # every object is accounted for: a move, or a reason why not
    found = {o["word"] for o in plan["objects"]} | {u["word"] for u in plan["unmatched"]}
    assert found == {"apple", "orange", "plate"}
    assert plan["done"] is False or all(o["within_tolerance"] for o in plan["objects"])
    # the request id reached every service
    for service in ("generator", "attention", "matcher"):
        assert any(service in m and f"request_id=task-{mode}" in m for m in caplog.messages), service

    track = plan["track"]
    assert track["looks"] == 1
    real_ids = {(o["word"], o["instance"]) for o in plan["objects"]} | {
        (u["word"], u["instance"]) for u in plan["unmatched"] if u["side"] == "real" and u["instance"] is not None}
    assert {(t["word"], t["id"]) for t in track["objects"]} == real_ids

    # The same frame again, the robot having moved nothing: the same objects under the same ids, their
    # readings averaged over the two looks.
    again = httpx.post(orch + "/v1/rearrange", json=body | dict(goal=goal, track=track, moved=[]), timeout=120)
    assert again.status_code == 200, again.text
    second = again.json()
    assert "generate" not in second["timings"] and "invert" in second["timings"]
    assert second["goal"] == goal  # kept, not regenerated
    assert second["track"]["looks"] == 2
    first_by_id = {(o["word"], o["instance"]): o for o in plan["objects"]}
    assert {(o["word"], o["instance"]) for o in second["objects"]} == set(first_by_id)
    for o in second["objects"]:
        assert o["readings"] == 2
        assert np.allclose(o["pick"]["position"], first_by_id[o["word"], o["instance"]]["pick"]["position"], atol=1e-6)

    # Refused: a track without its goal, a move of an instance the track does not hold, moves without a track.
    for extra, loc in ((dict(track=track), ["track"]),
                       (dict(goal=goal, track=track, moved=[dict(word="apple", instance=9)]), ["moved", 0]),
                       (dict(goal=goal, moved=[]), ["moved"]),
                       (dict(goal=goal, track=dict(track, looks=0)), ["track", "looks"])):
        r = httpx.post(orch + "/v1/rearrange", json=body | extra, timeout=60)
        assert r.status_code == 422, r.text
        assert r.json()["detail"][0]["loc"][1:] == loc, r.json()


def turned_jpeg(w: int, h: int) -> str:
    """A JPEG whose EXIF says "turn me 90 degrees to display"."""
    import base64
    import io

    from PIL import Image

    exif = Image.Exif()
    exif[0x0112] = 6
    buf = io.BytesIO()
    Image.fromarray(np.zeros((h, w, 3), np.uint8)).save(buf, format="JPEG", exif=exif)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def kept_goal(**framing) -> dict:
    """A goal as a client sends it back, with its framing's fields replaced."""
    return dict(prompt=PROMPT, objects=PROMPT.split(", "), mode="3dof", seed=0,
                image=codec.encode_rgb(np.zeros((64, 64, 3), np.uint8)), representations={},
                framing=dict(frame=[64, 64], work=[64, 64], fit="crop", seen=[0, 0, 64, 64], scale=1.0) | framing)


@pytest.mark.parametrize(
    ("patch", "loc"),
    [
        (lambda b: b.update(mode="6dof") or b["frame"].pop("depth"), ["frame", "depth"]),
        (lambda b: b.update(mode="6dof") or b["frame"].pop("intrinsics"), ["frame", "intrinsics"]),
        (lambda b: b["frame"].update(color="@@@"), ["frame", "color"]),
        (lambda b: b["frame"].update(color=codec.encode_rgb(np.zeros((8, 64, 3), np.uint8))),
         ["frame", "color", "height"]),
        (lambda b: b["frame"].update(color=codec.encode_rgb(np.zeros((60, 64, 3), np.uint8))), ["frame", "depth"]),
        (lambda b: b.update(work_size=60), ["work_size"]),
        (lambda b: b["frame"].update(color=turned_jpeg(64, 64)), ["frame", "color"]),  # EXIF turn, depth and K not
        (lambda b: b["frame"].update(depth=codec.encode_depth_mm(np.ones((32, 32)))), ["frame", "depth"]),
        (lambda b: b["frame"].update(depth=codec.encode_depth_mm(np.zeros((64, 64)))), ["frame", "depth"]),
        (lambda b: b["frame"]["intrinsics"].update(fx=0), ["frame", "intrinsics", "fx"]),
        (lambda b: b["frame"]["intrinsics"].update(fy=5e-324), ["frame", "intrinsics", "fy"]),  # was a 500
        (lambda b: b.update(goal=kept_goal(frame=[])), ["goal", "framing", "frame"]),  # was a 500 (IndexError)
        (lambda b: b.update(goal=kept_goal(seen=[0, 0])), ["goal", "framing", "seen"]),
        (lambda b: b.update(objects=["banana"]), ["objects", 0]),
        (lambda b: b.update(mode="4dof"), ["mode"]),
        (lambda b: b.update(steps=1), ["steps"]),
        (lambda b: b.update(goal_attempts=0), ["goal_attempts"]),
        (lambda b: b.update(goal_attempts=9), ["goal_attempts"]),
    ],
)
def test_bad_input_is_422_naming_the_field(orch, patch, loc):
    body = dict(prompt=PROMPT, steps=4, frame=frame())
    patch(body)
    r = httpx.post(orch + "/v1/rearrange", json=body, timeout=60)
    assert r.status_code == 422, r.text
    assert any(d["loc"][1:] == loc for d in r.json()["detail"]), r.json()


def test_a_new_goal_is_the_best_of_its_seeds(orch):
    """goal_attempts=3 keeps the first goal that gives every object a place, else the best of three, as
    each seed's goal alone scores it; re-observing a kept goal generates none."""
    body = dict(prompt=PROMPT, steps=4, seed=11, frame=frame())
    alone = [httpx.post(orch + "/v1/rearrange", json=body | dict(seed=11 + k, goal_attempts=1), timeout=120).json()
             for k in range(3)]
    assert [p["goals_generated"] for p in alone] == [1, 1, 1] and [p["goal"]["seed"] for p in alone] == [11, 12, 13]
    scores = [goal_score([UnmatchedOut(**u) for u in p["unmatched"]], 3, [ObjectPlanOut(**o) for o in p["objects"]])
              for p in alone]
    tried = next((k + 1 for k, sc in enumerate(scores) if sc == (0, 0, 0)), 3)
    best = min(range(tried), key=lambda k: scores[k])
    r = httpx.post(orch + "/v1/rearrange", json=body | dict(goal_attempts=3), timeout=120)
    assert r.status_code == 200, r.text
    plan = r.json()
    assert plan["goals_generated"] == tried and plan["goal"]["seed"] == 11 + best
    # The same goal, to floating point: batched with the inversion in other rows than alone, its pixels
    # can differ by a level, and then its PNG bytes.
    kept, single = plan["goal"], alone[best]["goal"]
    assert {k: v for k, v in kept.items() if k not in ("image", "representations")} == {
        k: v for k, v in single.items() if k not in ("image", "representations")}
    diff = np.abs(codec.decode_rgb(kept["image"]).astype(int) - codec.decode_rgb(single["image"]).astype(int))
    assert diff.max() <= 3, diff.max()
    assert kept["representations"].keys() == single["representations"].keys()
    for w, rep in kept["representations"].items():
        a = codec.decode_mask(rep["region"], "region")
        b = codec.decode_mask(single["representations"][w]["region"], "region")
        assert (a ^ b).sum() <= max(2, 0.05 * (a | b).sum()), w
    assert [(u["word"], u["side"], u["reason"]) for u in plan["unmatched"]] == [
        (u["word"], u["side"], u["reason"]) for u in alone[best]["unmatched"]]
    assert sum("generating one from seed" in w for w in plan["warnings"]) == tried - 1
    again = httpx.post(orch + "/v1/rearrange", json=body | dict(goal=plan["goal"]), timeout=120).json()
    assert again["goals_generated"] == 0 and again["goal"] == plan["goal"]


def test_reobservation_is_checked_against_the_kept_goal(orch):
    body = dict(prompt=PROMPT, mode="6dof", steps=3, frame=frame("6dof"))
    goal = httpx.post(orch + "/v1/rearrange", json=body, timeout=120).json()["goal"]
    no_depth = dict(prompt=PROMPT, steps=3, goal=goal, frame={k: v for k, v in frame("6dof").items() if k != "depth"})
    r = httpx.post(orch + "/v1/rearrange", json=no_depth, timeout=60)  # mode left at 3dof, the goal's is 6dof
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "frame", "depth"], r.text
    bad_goal = dict(body, goal=dict(goal, prompt=""))
    r = httpx.post(orch + "/v1/rearrange", json=bad_goal, timeout=60)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "goal", "prompt"], r.text
    tiny_region = codec.encode_mask(np.ones((8, 8), bool))
    bad_reps = dict(goal, representations={w: {"region": tiny_region} for w in goal["representations"]})
    r = httpx.post(orch + "/v1/rearrange", json=dict(body, goal=bad_reps), timeout=120)
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"][:3] == ["body", "goal", "representations"], r.text


def test_a_service_down_is_503_naming_it_and_readyz_says_so(services):
    g, a, m = services
    dead = f"http://127.0.0.1:{free_port()}"
    app = orchestrator_app(OrchestratorSettings(generator_url=dead, attention_url=a, matcher_url=m, retries=1))
    with live_server(app, ready_path=None) as o:
        r = httpx.post(o + "/v1/rearrange", json=dict(prompt=PROMPT, steps=4, frame=frame()), timeout=60)
        assert r.status_code == 503 and r.json()["service"] == "generator", r.text
        ready = httpx.get(o + "/readyz")
        assert ready.status_code == 503 and "generator unreachable" in ready.json()["detail"]
    with live_server(orchestrator_app(OrchestratorSettings(generator_url=g, attention_url=a, matcher_url=m))) as o:
        assert httpx.get(o + "/readyz").status_code == 200


def test_a_slow_service_is_504_naming_it(services, orch):
    g, a, m = services
    body = dict(prompt=PROMPT, steps=4, frame=frame())
    goal = httpx.post(orch + "/v1/rearrange", json=body, timeout=120).json()["goal"]
    app = orchestrator_app(OrchestratorSettings(generator_url=g, attention_url=a, matcher_url=m,
                                                inference_timeout_s=0.001))
    with live_server(app) as o:
        r = httpx.post(o + "/v1/rearrange", json=body | dict(goal=goal), timeout=60)
        assert r.status_code == 504 and r.json()["service"] == "attention", r.text


def test_api_key(services):
    g, a, m = services
    app = orchestrator_app(OrchestratorSettings(generator_url=g, attention_url=a, matcher_url=m, api_key="s3cret"))
    with live_server(app) as o:
        body = dict(prompt=PROMPT, steps=4, frame=frame())
        assert httpx.post(o + "/v1/rearrange", json=body, timeout=60).status_code == 401
        r = httpx.post(o + "/v1/rearrange", json=body, headers={"Authorization": "Bearer s3cret"}, timeout=120)
        assert r.status_code == 200, r.text


def test_a_client_that_leaves_stops_the_model_work_behind_it(orch):
    """Robot bridge gives up -> the orchestrator cancels its calls -> generator and attention stop."""
    slow = dict(prompt=PROMPT, steps=200, work_size=256, frame=frame(size=256))  # minutes of work on a CPU
    with pytest.raises(httpx.ReadTimeout):
        httpx.post(orch + "/v1/rearrange", json=slow, timeout=2.0)
    deadline = time.monotonic() + 10
    while ENGINE.in_flight or ENGINE.queue_depth:
        assert time.monotonic() < deadline, "the model services still work for a client that left"
        time.sleep(0.05)
    assert httpx.post(orch + "/v1/rearrange", json=dict(prompt=PROMPT, steps=2, frame=frame()),
                      timeout=60).status_code == 200


def test_timeouts_shrink_down_the_chain(services):
    """bridge > orchestrator > services: each waits longer than what it calls, and tells it how long it will wait
    (x-paca-timeout-s), so the service that runs out answers its own 504, and nothing works on for nobody."""
    from services.matcher.settings import MatcherSettings
    from services.robot_bridge.settings import BridgeSettings

    orch_s = OrchestratorSettings()
    assert BridgeSettings().request_timeout_s > orch_s.plan_timeout_s > orch_s.inference_timeout_s
    assert orch_s.inference_timeout_s > max(GeneratorSettings().request_timeout_s,
                                            AttentionSettings().request_timeout_s)
    assert orch_s.match_timeout_s > MatcherSettings().request_timeout_s

    g, a, m = services
    slow = dict(prompt=PROMPT, steps=200, work_size=256, frame=frame(size=256))  # minutes of work on a CPU
    for settings, headers in ((dict(), {"x-paca-timeout-s": "3"}), (dict(plan_timeout_s=3.0), {})):
        app = orchestrator_app(OrchestratorSettings(generator_url=g, attention_url=a, matcher_url=m, **settings))
        with live_server(app) as o:
            t0 = time.monotonic()
            r = httpx.post(o + "/v1/rearrange", json=slow, headers=headers, timeout=60)
            took = time.monotonic() - t0
            assert r.status_code == 504 and r.json()["service"] in ("generator", "attention"), r.text
            assert "deadline" in r.json()["detail"], r.text  # the service's own answer, not our read timeout
            assert took < 8, took
            deadline = time.monotonic() + 10
            while ENGINE.in_flight or ENGINE.queue_depth:
                assert time.monotonic() < deadline, "the model services still work for a plan that ran out"
                time.sleep(0.05)


@pytest.mark.parametrize("value", ["soon", "0", "-3", "nan", "inf"])
def test_a_bad_timeout_header_is_400_naming_it(orch, services, value):
    g, _, _ = services
    for url, path, body in ((orch, "/v1/rearrange", dict(prompt=PROMPT, steps=2, frame=frame())),
                            (g, "/v1/generate", dict(prompt=PROMPT, steps=2))):
        r = httpx.post(url + path, json=body, headers={"x-paca-timeout-s": value}, timeout=60)
        assert r.status_code == 400 and "x-paca-timeout-s" in r.json()["detail"], (path, r.text)
