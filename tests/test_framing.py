"""A frame of any size meets the model's square working size, and its results come back onto the frame."""

from __future__ import annotations

import numpy as np
import pytest

from paca import codec
from paca.errors import InputError
from paca.framing import Framing
from paca.goal.lines import framed_line_map


def test_crop_sees_the_centre_square_and_maps_back_onto_it():
    f = Framing.of(480, 848, 64, "crop")
    assert f.seen == (184, 0, 664, 480)
    assert f.to_dict() == {"frame": [848, 480], "work": [64, 64], "fit": "crop", "seen": [184, 0, 664, 480],
                           "scale": 64 / 480}
    frame = np.zeros((480, 848, 3), np.uint8)
    frame[120:240, 300:420] = 200  # a block 7.5 working pixels per frame pixel: 16 x 16 working pixels
    work = f.to_work(frame)
    assert work.shape == (64, 64, 3)
    rows, cols = np.nonzero(work[..., 0] > 100)
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (16, 31, 15, 30)  # edge cells by their coverage
    mask = work[..., 0] > 100
    back = f.to_frame(mask)
    assert back.shape == (480, 848)
    assert not back[:, :184].any() and not back[:, 664:].any()  # not seen: nothing there
    truth = frame[..., 0] > 100
    assert (back & truth).sum() / (back | truth).sum() > 0.9


def test_pad_sees_the_whole_frame_with_bars():
    f = Framing.of(720, 1280, 64, "pad")
    assert (f.x0, f.y0, f.side) == (0, -280, 1280)
    assert f.seen == (0, 0, 1280, 720)
    assert f.seen_mask().all()
    x0, y0, x1, y1 = f.work_seen()
    assert (x0, x1) == (0, 64) and (y0, y1) == (14, 50)
    frame = np.full((720, 1280), 1.0, np.float32)
    work = f.to_work(frame, fill=0.0)
    assert work[:y0].max() == 0.0 and work[y1:].max() == 0.0 and work[y0:y1].min() == pytest.approx(1.0)
    back = f.to_frame(work)
    assert back.shape == (720, 1280)
    assert np.abs(back[30:-30] - 1.0).max() < 1e-6


def test_square_frame_at_the_working_size_is_untouched():
    f = Framing.of(64, 64, 64, "crop")
    img = np.arange(64 * 64, dtype=np.float32).reshape(64, 64)
    assert f.identity and f.to_work(img) is img and f.to_frame(img) is img


@pytest.mark.parametrize(("args", "field"), [
    ((8, 64, 64, "crop"), "frame.height"),
    ((64, 5000, 64, "crop"), "frame.width"),
    ((64, 64, 64, "stretch"), "fit"),
])
def test_frames_out_of_range_name_the_field(args, field):
    with pytest.raises(InputError) as err:
        Framing.of(*args)
    assert err.value.field == field


def test_padded_line_map_drops_the_bars_edges_and_keeps_the_scene_lines():
    frame = np.full((480, 848, 3), 90, np.uint8)
    frame[200:204, 100:700] = 255  # one bright horizontal bar: a scene line
    f = Framing.of(480, 848, 128, "pad")
    lines = framed_line_map(f.to_work(frame), f)
    _, y0, _, y1 = f.work_seen()
    assert lines.count >= 1
    ys = lines.segments[:, [1, 3]]
    assert (np.abs(ys - y0) > 2).all() and (np.abs(ys - (y1 - 1)) > 2).all()  # nothing along a bar
    assert ((ys > y0 + 2) & (ys < y1 - 3)).all()


def test_relative_depth_keeps_no_value_apart_from_zero():
    depth = np.array([[0.0, 0.5], [1.0, np.nan]], np.float32)
    back = codec.decode_relative_depth(codec.encode_relative_depth(depth), "d")
    assert np.isnan(back[1, 1]) and np.isfinite(back[[0, 0, 1], [0, 1, 0]]).all()
    assert np.abs(back[[0, 0, 1], [0, 1, 0]] - [0.0, 0.5, 1.0]).max() <= 1.0 / 65535
