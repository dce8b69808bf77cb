"""Matcher input caps: words the request names, mask sizes from PNG headers, components per word, box-sized instances.

A few hundred bytes of PNG can draw hundreds of objects; these tests show such a request answers with at most the
cap fitted and the rest reported, and that what the matcher keeps per instance is its bounding box, not the frame.
"""

from __future__ import annotations

import base64
import io
import re
import struct
import tracemalloc
import zlib

import httpx
import numpy as np
import pytest
from PIL import Image
from pydantic import ValidationError

from paca import codec
from paca.limits import MAX_INSTANCES_PER_WORD
from paca.matching import TOO_MANY_INSTANCES, MatchConfig, capped_instances, describe, instances, match, split_instances
from paca.scenes import make_goal_pair, top_down_camera
from services.matcher.app import create_app
from services.matcher.settings import MatcherSettings
from tests.conftest import live_server
from tests.test_matching import oracle


def wire(reps: dict) -> dict:
    return {w: {"region": codec.encode_mask(r["region"]), "core": codec.encode_mask(r["core"])}
            for w, r in reps.items()}


def claims(width: int, height: int) -> str:
    """An 8-bit PNG whose header says width x height but whose pixels are those of a 16 x 16 image: decoding
    it fails, so a refusal that names its size was read from the header alone."""
    buf = io.BytesIO()
    Image.fromarray(np.zeros((16, 16), np.uint8), mode="L").save(buf, format="PNG")
    raw = bytearray(buf.getvalue())
    ihdr = bytes(raw[12:16]) + struct.pack(">II", width, height) + bytes(raw[24:29])
    raw[16:24] = struct.pack(">II", width, height)
    raw[29:33] = struct.pack(">I", zlib.crc32(ihdr))
    return base64.b64encode(bytes(raw)).decode("ascii")


def grid(shape: tuple[int, int], rows: int, shift: int = 0, side: int = 15, pitch: int = 16) -> np.ndarray:
    """side x side squares every `pitch` pixels in the first `rows` rows: one 225 px component each (at 256 px
    the smallest an instance may be is 66 px, MatchConfig.min_area_share)."""
    m = np.zeros(shape, bool)
    for v in range(0, rows, pitch):
        for u in range(0, shape[1] - side, pitch):
            m[v + shift:v + shift + side, u + shift:u + shift + side] = True
    return m


def table(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """A table receding from the camera (metric real depth) and the same depth as a relative goal depth."""
    z = 0.5 + 0.0004 * np.arange(shape[0])[:, None] * np.ones((1, shape[1]))
    return z, (z - 0.45) / 0.2


@pytest.fixture(scope="module")
def url():
    with live_server(create_app(MatcherSettings())) as u:
        yield u


@pytest.fixture(scope="module")
def topdown():
    return make_goal_pair(["apple", "fork", "plate"], camera=top_down_camera(128), seed=3)


def _body(scene_pair, depth: bool = True) -> dict:
    real, goal, _ = scene_pair
    fx, fy, cx, cy = real.intrinsics
    body = dict(mode="3dof", real=dict(objects=wire(oracle(real))), goal=dict(objects=wire(oracle(goal))))
    if depth:
        body |= dict(intrinsics=dict(fx=fx, fy=fy, cx=cx, cy=cy))
        body["real"]["depth"] = codec.encode_depth_mm(real.depth)
    return body


# --- words -------------------------------------------------------------------------------------------------


def test_named_objects_plan_as_without(url, topdown):
    plain = httpx.post(url + "/v1/match", json=_body(topdown, depth=False), timeout=60)
    named = httpx.post(url + "/v1/match", json=_body(topdown, depth=False) | {"objects": ["apple", "fork", "plate"]},
                       timeout=60)
    assert plain.status_code == named.status_code == 200, named.text
    assert len(named.json()["objects"]) == 3 and named.json()["unmatched"] == []
    assert named.json()["objects"] == plain.json()["objects"]


@pytest.mark.parametrize("side", ["real", "goal"])
def test_a_word_outside_the_requests_objects_is_422_naming_it(url, topdown, side):
    body = _body(topdown) | {"objects": ["apple", "fork", "plate"]}
    body[side]["objects"]["pear"] = body[side]["objects"]["apple"]
    r = httpx.post(url + "/v1/match", json=body, timeout=60)
    assert r.status_code == 422, r.text
    [err] = r.json()["detail"]
    assert err["loc"] == ["body", side, "objects", "pear"]
    assert err["msg"] == "'pear' is not one of the request's objects ['apple', 'fork', 'plate']"


# --- sizes from the header ---------------------------------------------------------------------------------


def _set(body: dict, path: str, value: str) -> None:
    *head, last = path.split(".")
    node = body
    for key in head:
        node = node[key]
    node[last] = value


@pytest.mark.parametrize(
    ("depth", "field", "image", "msg"),
    [
        (True, "goal.objects.apple.region", claims(4000, 4000),
         "is 4000x4000 pixels, not the frame's 128x128 (the size of real.depth)"),
        (True, "real.objects.fork.core", claims(128, 64), "is 128x64 pixels, not the frame's 128x128 (the size of "
                                                          "real.depth)"),
        (True, "goal.depth", claims(4096, 4096), "is 4096x4096 pixels, not the frame's 128x128 (the size of "
                                                 "real.depth)"),
        (False, "goal.objects.plate.core", claims(64, 64), "is 64x64 pixels, not the frame's 128x128 (the size of "
                                                           "real.objects.apple.region)"),
        (True, "real.depth", claims(8, 4000), "is 8x4000 pixels; a frame's sides are 16 to 4096 pixels"),
        (False, "real.objects.apple.region", claims(4097, 16), "is 4097x16 pixels; a frame's sides are 16 to 4096 "
                                                               "pixels"),
    ],
)
def test_an_image_of_another_size_is_422_from_its_header(url, topdown, depth, field, image, msg):
    """The claimed images cannot be decoded: a refusal naming their size never decoded them."""
    body = _body(topdown, depth)
    _set(body, field, image)
    r = httpx.post(url + "/v1/match", json=body, timeout=60)
    assert r.status_code == 422, r.text
    [err] = r.json()["detail"]
    assert err["loc"] == ["body", *field.split(".")]
    assert err["msg"] == msg


def test_an_image_of_the_frames_size_is_still_decoded_and_checked(url, topdown):
    body = _body(topdown)
    body["goal"]["objects"]["apple"]["region"] = claims(128, 128)
    r = httpx.post(url + "/v1/match", json=body, timeout=60)
    assert r.status_code == 422, r.text
    [err] = r.json()["detail"]
    assert err["loc"] == ["body", "goal", "objects", "apple", "region"]
    assert err["msg"].startswith("is not a decodable PNG or JPEG image")


# --- components per word -----------------------------------------------------------------------------------


def test_capped_instances_keep_the_largest_in_raster_order():
    region = np.zeros((64, 96), bool)
    for v, u, h, w in [(2, 2, 5, 6), (2, 40, 10, 10), (20, 2, 5, 10), (20, 40, 4, 5), (40, 2, 8, 10), (60, 60, 2, 2)]:
        region[v:v + h, u:u + w] = True  # areas 30, 100, 50, 20, 80 in raster order, then a 4 px speck
    assert [i.area for i in split_instances("apple", region, None)] == [30, 100, 50, 20, 80]
    kept, past = capped_instances("apple", region, None, max_instances=3)
    assert [(i.index, i.area) for i in kept] == [(0, 100), (1, 50), (2, 80)]
    assert past == [30, 20]
    assert [i.area for i in split_instances("apple", region, None, max_instances=3)] == [100, 50, 80]


def test_match_reports_the_smallest_components_past_the_cap():
    shape = (96, 128)
    real, goal = np.zeros(shape, bool), np.zeros(shape, bool)
    for v, u, s in [(5, 5, 20), (5, 60, 15), (60, 5, 10)]:
        real[v:v + s, u:u + s] = True
        goal[v + 4:v + 4 + s, u + 6:u + 6 + s] = True
    res = match({"apple": {"region": goal}}, {"apple": {"region": real}},
                config=MatchConfig(max_instances_per_word=2))
    assert sorted(m.pick_pixel for m in res.objects) == [(14.5, 14.5), (67.0, 12.0)]  # the 400 and 225 px squares
    assert [m.delta["x"] for m in res.objects] == pytest.approx([6.0, 6.0])
    assert [u.to_dict() for u in res.unmatched] == [
        {"word": "apple", "side": side, "instance": None, "reason": TOO_MANY_INSTANCES,
         "detail": "1 of its 3 components of at least 20 px (100-100 px) are past the cap of 2 per word: "
                   "the largest are matched"} for side in ("real", "goal")]
    assert len(match({"apple": {"region": goal}}, {"apple": {"region": real}}).objects) == 3


@pytest.mark.parametrize("mode", ["3dof", "6dof"])
def test_hundreds_of_tiny_components_answer_with_the_cap(url, monkeypatch, mode):
    """240 squares of 225 px per side from a small PNG: 16 are described and fitted, the rest reported in one
    entry per side (an entry each would be megabytes of answer)."""
    shape = (256, 258)  # the shifted squares of the last column whole
    real, goal = grid(shape, 240), grid(shape, 240, shift=2)
    body = dict(mode=mode, real=dict(objects={"apple": {"region": codec.encode_mask(real)}}),
                goal=dict(objects={"apple": {"region": codec.encode_mask(goal)}}))
    if mode == "6dof":
        z, rel = table(shape)
        body |= dict(intrinsics=dict(fx=300.0, fy=300.0, cx=129.0, cy=128.0))
        body["real"]["depth"] = codec.encode_depth_mm(z)
        body["goal"] |= dict(depth=codec.encode_map(rel), depth_kind="relative")
    assert len(codec.encode_mask(real)) < 1000
    described = []
    monkeypatch.setattr(instances, "describe", lambda *a, **k: described.append(a[0]) or describe(*a, **k))
    r = httpx.post(url + "/v1/match", json=body, timeout=60)
    assert r.status_code == 200, r.text
    out = r.json()
    assert len(described) == 2 * MAX_INSTANCES_PER_WORD == 32
    moves: dict[int, list[dict]] = {}  # per object its entries: two for one that swaps through a free spot
    for m in sorted(out["objects"], key=lambda m: m["step"]):
        moves.setdefault(m["instance"], []).append(m)
    assert len(moves) == 16 and len(out["objects"]) == 16 + sum(m["staged"] for m in out["objects"])
    # the first row's squares on both sides (labels run in raster order, and equal areas keep it)
    assert sorted(ms[0]["pick_pixel"][0] for ms in moves.values()) == [7.0 + 16 * i for i in range(16)]
    assert sorted(ms[-1]["place_pixel"][0] for ms in moves.values()) == [9.0 + 16 * i for i in range(16)]
    if mode == "3dof":  # in 6dof identical squares' footprints differ by their rasters more than by travel
        assert {ms[-1]["place_pixel"][0] - ms[0]["pick_pixel"][0] for ms in moves.values()} == {2.0}
    assert out["unmatched"] == [
        {"word": "apple", "side": side, "instance": None, "reason": "too_many_instances",
         "detail": "224 of its 240 components of at least 66 px (225-225 px) are past the cap of 16 per word: "
                   "the largest are matched"} for side in ("real", "goal")]
    assert len(r.content) < 30_000  # 16 entries and their 16 tracks


def test_max_instances_per_word_is_a_setting(monkeypatch):
    monkeypatch.setenv("PACA_MAX_INSTANCES_PER_WORD", "4")
    settings = MatcherSettings()
    assert settings.max_instances_per_word == 4
    shape = (256, 256)
    body = dict(real=dict(objects={"apple": {"region": codec.encode_mask(grid(shape, 240))}}),
                goal=dict(objects={"apple": {"region": codec.encode_mask(grid(shape, 240, shift=2))}}))
    with live_server(create_app(settings)) as u:
        out = httpx.post(u + "/v1/match", json=body, timeout=60).json()
    assert len(out["objects"]) == 4
    assert [re.match(r"\d+ of its \d+", e["detail"]).group() for e in out["unmatched"]] == ["236 of its 240"] * 2
    monkeypatch.setenv("PACA_MAX_INSTANCES_PER_WORD", "0")
    with pytest.raises(ValidationError, match="max_instances_per_word"):
        MatcherSettings()


# --- per-instance arrays are bounding-box sized --------------------------------------------------------------


def test_instances_are_their_bounding_boxes():
    frame = (1024, 1536)
    region, core = np.zeros(frame, bool), np.zeros(frame, bool)
    region[100:110, 900:915] = True  # 10 x 15
    region[600:640, 20:30] = True
    region[600:610, 30:60] = True  # an L: 40 x 40 box, 700 px
    core[102:108, 903:912] = True
    bar, ell = split_instances("pen", region, core)
    assert (bar.origin, bar.mask.shape, bar.core_mask.shape, bar.frame) == ((100, 900), (10, 15), (10, 15), frame)
    assert (ell.origin, ell.mask.shape, ell.area) == ((600, 20), (40, 40), 700)
    assert bar.mask.all() and int(bar.core_mask.sum()) == 54
    # on the whole frame, as before: the same masks and the same statistics as described on the frame
    on_frame = np.zeros(frame, bool)
    on_frame[100:110, 900:915] = True
    assert np.array_equal(bar.region, on_frame) and np.array_equal(bar.core, core & on_frame)
    full = describe("pen", 0, on_frame, core)
    assert full.mask.shape == (10, 15)
    for name in ("centroid", "covariance", "extent", "core_offset"):
        assert np.array_equal(getattr(bar, name), getattr(full, name)), name
    np.testing.assert_array_equal(bar.pixels, np.stack(np.nonzero(on_frame)[::-1], axis=1).astype(float))
    assert bar.contains(914, 109) and not bar.contains(915, 109) and not ell.contains(45, 630)
    assert bar.intersection(ell) == 0 and ell.intersection(ell) == 700


def _squares(shape: tuple[int, int], n: int, shift: int = 0) -> np.ndarray:
    m = np.zeros(shape, bool)
    for i in range(n):
        v, u = 40 + (i // 8) * 40 + shift, 40 + (i % 8) * 40 + shift
        m[v:v + 12, u:u + 12] = True
    return m


def test_6dof_memory_per_instance_is_its_box():
    """Two or sixteen objects per side in a 1024 x 1024 frame: the peak of what numpy allocates during the match
    grows by less than a quarter of one boolean frame (full-frame masks per instance added 4 frames per pair),
    and the instances the result keeps hold 2 bytes per pixel of their 12 x 12 boxes."""
    shape = (1024, 1024)
    z, rel = table(shape)
    peaks = {}
    for n in (2, 16):
        reps = [{"apple": {"region": _squares(shape, n, shift)}} for shift in (3, 0)]
        tracemalloc.start()
        res = match(*reps, mode="6dof", real_depth=z, goal_depth=rel, intrinsics=(1200.0, 1200.0, 512.0, 512.0),
                    config=MatchConfig(min_area=20))  # 144 px squares: specks of a 1024 px frame by default
        peaks[n] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert len(res.objects) == n and res.unmatched == []
        kept = [i for side in res.instances.values() for insts in side.values() for i in insts]
        assert len(kept) == 2 * n and {i.mask.shape for i in kept} == {(12, 12)}
        assert sum(i.mask.nbytes + i.core_mask.nbytes for i in kept) == 2 * n * 2 * 144
    assert peaks[16] - peaks[2] < shape[0] * shape[1] / 4
