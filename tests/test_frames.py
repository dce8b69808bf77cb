"""Real cameras' frames (100x100, 848x480, 1280x720) through the HTTP services with the toy model.

The model runs at its working size (64 px for toy) on the frame's centre square; masks, depth and
poses come back on the frame's own pixels with its own intrinsics, so a frame around the toy
world's view gets the plan of that view.
"""

from __future__ import annotations

import cv2
import httpx
import numpy as np
import pytest

from paca import codec
from paca.matching.instances import split_instances
from paca.matching.symmetry import pair_symmetry, symmetry_order
from paca.models import ModelSpec
from paca.scenes.world import world_prompt, world_scene
from services.attention.app import create_app as attention_app
from services.attention.settings import AttentionSettings
from services.common.engine import Engine
from services.generator.app import create_app as generator_app
from services.generator.settings import GeneratorSettings
from services.matcher.app import create_app as matcher_app
from services.orchestrator.app import create_app as orchestrator_app
from services.orchestrator.settings import OrchestratorSettings
from tests.conftest import live_server

WORDS = ["apple", "orange", "plate"]
STEPS = 12


@pytest.fixture(scope="module")
def stack():
    # One request at a time: these tests compare plans of different frames of one table to 1 cm, and a
    # plan's generate and invert sharing a tick or not (HTTP arrival decides) moves maps by ~1e-6, which
    # can flip a near-tied instance assignment; batching's own identity is tests/test_batching.py's.
    engine = Engine(ModelSpec(model="toy", device="cpu"), queue_size=4, max_batch=1)
    with (live_server(generator_app(GeneratorSettings(device="cpu", warmup=False), engine)) as g,
          live_server(attention_app(AttentionSettings(device="cpu", warmup=False), engine)) as a,
          live_server(matcher_app()) as m,
          live_server(orchestrator_app(OrchestratorSettings(generator_url=g, attention_url=a, matcher_url=m))) as o):
        yield dict(orchestrator=o, attention=a, generator=g)
    engine.shutdown()


def frame(mode: str, size: tuple[int, int] | None) -> dict:
    scene = world_scene(WORDS, mode, 3, frame=size)
    fx, fy, cx, cy = scene.intrinsics
    return dict(color=codec.encode_rgb(scene.rgb), depth=codec.encode_depth_mm(scene.depth),
                intrinsics=dict(fx=fx, fy=fy, cx=cx, cy=cy))


def plan(stack, mode: str, size: tuple[int, int] | None, **extra) -> dict:
    body = dict(prompt=world_prompt(WORDS, mode), objects=WORDS, mode=mode, seed=3, steps=STEPS, goal_attempts=1,
                frame=frame(mode, size)) | extra
    r = httpx.post(stack["orchestrator"] + "/v1/rearrange", json=body, timeout=300)
    assert r.status_code == 200, r.text
    return r.json()


@pytest.fixture(scope="module")
def square_plans(stack):
    return {mode: plan(stack, mode, None) for mode in ("3dof", "6dof")}


@pytest.mark.parametrize(("mode", "size"), [("3dof", (100, 100)), ("3dof", (848, 480)), ("3dof", (1280, 720)),
                                            ("6dof", (848, 480)), ("6dof", (1280, 720))])
def test_a_camera_frame_gets_the_plan_of_its_view(stack, square_plans, mode, size):
    w, h = size
    out = plan(stack, mode, size)
    side = min(w, h)
    assert out["framing"] == {"frame": [w, h], "work": [64, 64], "fit": "crop",
                              "seen": [(w - side) // 2, (h - side) // 2, (w + side) // 2, (h + side) // 2],
                              "scale": pytest.approx(64 / side)}
    assert out["goal"]["framing"] == out["framing"]
    assert codec.decode_rgb(out["goal"]["image"]).shape == (h, w, 3)
    for rep in [*out["real_representations"].values(), *out["goal"]["representations"].values()]:
        assert codec.decode_mask(rep["region"], "region").shape == (h, w)
    if mode == "6dof":
        depth = codec.decode_relative_depth(out["goal"]["depth"], "depth")
        assert depth.shape == (h, w)
        x0, y0, x1, y1 = out["framing"]["seen"]
        assert np.isfinite(depth[y0:y1, x0:x1]).all()
        assert np.isnan(depth[:, :x0]).all() and np.isnan(depth[:, x1:]).all()  # unseen: no value, not 0
    # the same table through the square camera: the same objects, picks within a centimetre
    ref = {o["word"]: o for o in square_plans[mode]["objects"]}
    got = {o["word"]: o for o in out["objects"]}
    assert set(got) == set(ref) and len(got) >= 2
    near = np.ones((3 * side // 64 * 2 + 1,) * 2, np.uint8)  # three working pixels
    for word, o in got.items():
        assert np.linalg.norm(np.subtract(o["pick"]["position"], ref[word]["pick"]["position"])) < 0.01, word
        u, v = o["pick_pixel"]
        assert 0 <= u < w and 0 <= v < h
        # the place, seen through the frame's own intrinsics, lies on the goal's object in the frame's pixels
        goal = codec.decode_mask(out["goal"]["representations"][word]["region"], word).astype(np.uint8)
        u, v = (round(c) for c in o["place_pixel"])
        assert cv2.dilate(goal, near)[v, u], (word, o["place_pixel"])
        if mode == "3dof":  # a text-only goal does not depend on the frame: the same goal, the same place
            assert np.linalg.norm(np.subtract(o["place"]["position"], ref[word]["place"]["position"])) < 0.01, word


def test_pad_sees_the_whole_frame(stack):
    out = plan(stack, "3dof", (848, 480), fit="pad")
    assert out["framing"]["fit"] == "pad" and out["framing"]["seen"] == [0, 0, 848, 480]
    assert out["framing"]["scale"] == pytest.approx(64 / 848)
    assert {o["word"] for o in out["objects"]} | {u["word"] for u in out["unmatched"]} == set(WORDS)


def test_reobserving_with_another_frame_size_is_refused(stack):
    first = plan(stack, "3dof", (848, 480))
    body = dict(prompt=world_prompt(WORDS, "3dof"), objects=WORDS, steps=STEPS, frame=frame("3dof", (1280, 720)),
                goal=first["goal"])
    r = httpx.post(stack["orchestrator"] + "/v1/rearrange", json=body, timeout=120)
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == ["body", "frame", "color"]
    assert "848x480" in r.json()["detail"][0]["msg"]


def _png(w: int, h: int) -> str:
    return codec.encode_rgb(np.full((h, w, 3), 120, np.uint8))


@pytest.mark.parametrize(("patch", "loc"), [
    (dict(frame=dict(color=_png(8, 64))), ["body", "frame", "color", "width"]),
    (dict(frame=dict(color=_png(64, 4100))), ["body", "frame", "color", "height"]),
    (dict(work_size=100), ["body", "work_size"]),
    (dict(work_size=2048), ["body", "work_size"]),
    (dict(fit="stretch"), ["body", "fit"]),
])
def test_frames_and_working_sizes_out_of_range_get_a_422_naming_the_field(stack, patch, loc):
    body = dict(prompt="apple, plate", steps=STEPS, frame=dict(color=_png(64, 64))) | patch
    r = httpx.post(stack["orchestrator"] + "/v1/rearrange", json=body, timeout=120)
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == loc, r.text


def test_invert_takes_a_frame_whose_sides_are_no_multiple_of_eight(stack):
    scene = world_scene(WORDS, "3dof", 3, frame=(100, 100))
    body = dict(image=codec.encode_rgb(scene.rgb), prompt=world_prompt(WORDS, "3dof"), objects=WORDS, steps=STEPS)
    r = httpx.post(stack["attention"] + "/v1/invert", json=body, timeout=120)
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["framing"]["frame"] == [100, 100] and out["framing"]["work"] == [64, 64]
    assert codec.decode_rgb(out["reconstruction"]).shape == (100, 100, 3)
    # the plate's region lies where the plate is in the 100 px frame
    region = codec.decode_mask(out["objects"]["plate"]["region"], "plate")
    truth = scene.masks["plate"][0]
    assert (region & truth).sum() / (region | truth).sum() > 0.4


def test_outlines_are_judged_at_the_models_detail_not_the_frames(stack):
    """A book the model drew at 64 px fits itself under a half turn; stretched over the frame's 480 px it
    no longer does within a frame pixel. The plan's symmetry is the one read at `framing.scale` from the
    masks it returns (a table of bench/physics.py's: mug and book)."""
    scene = world_scene(None, "6dof", 2**31 + 10_002, frame=(848, 480))
    words = list(dict.fromkeys(scene.words))
    fx, fy, cx, cy = scene.intrinsics

    def order(rep: dict, detail: float) -> int:
        mask = codec.decode_mask(rep["region"], "region")
        inst = max(split_instances("x", mask, None), key=lambda i: i.area)
        return symmetry_order(inst.mask, inst.elongation, detail=detail)

    # The premise is a goal whose outline reads otherwise at the two details; which seed draws one is the
    # model's (seed 2 for the committed toy model), so the test looks for it and fails if none does.
    frame = dict(color=codec.encode_rgb(scene.rgb), depth=codec.encode_depth_mm(scene.depth),
                 intrinsics=dict(fx=fx, fy=fy, cx=cx, cy=cy))
    for seed in (2, 0, 1, 3, 4, 5):
        body = dict(prompt=world_prompt(scene.words, "6dof"), objects=words, mode="6dof", seed=seed, steps=STEPS,
                    goal_attempts=1, frame=frame)
        r = httpx.post(stack["orchestrator"] + "/v1/rearrange", json=body, timeout=300)
        assert r.status_code == 200, r.text
        out = r.json()
        scale = out["framing"]["scale"]
        assert scale == pytest.approx(64 / 480)
        reps = {"real": out["real_representations"], "goal": out["goal"]["representations"]}
        judged = {o["word"]: o["symmetry"] for o in out["objects"]}
        assert set(judged) == set(words)
        at = {d: {w: pair_symmetry(order(reps["real"][w], d), order(reps["goal"][w], d)) for w in words}
              for d in (scale, 1.0)}
        assert judged == at[scale], seed  # every plan is judged at the model's detail
        if at[scale] != at[1.0]:  # the frame's pixels would have judged otherwise
            break
    else:
        pytest.fail("no goal of seeds 0 to 5 drew an outline whose symmetry differs at the two details")
