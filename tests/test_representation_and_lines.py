import cv2
import numpy as np
import pytest

from paca.attention.representation import joint_representation
from paca.errors import InputError
from paca.goal import generate_goal, hough_line_map


def test_joint_representation_thresholds():
    mid = np.array([[0.0, 0.29, 0.3, 1.0]], dtype=np.float32)
    final = np.array([[0.95, 0.5, 0.89, 0.9]], dtype=np.float32)
    rep = joint_representation(mid, final)
    assert rep.region.tolist() == [[False, False, True, True]]
    assert rep.core.tolist() == [[True, False, False, True]]
    assert rep.joint.tolist() == [[1, 0, 1, 2]]
    other = joint_representation(mid, final, tau_region=0.25, tau_core=0.5)
    assert other.region.tolist() == [[False, True, True, True]]
    assert other.core.tolist() == [[True, True, True, True]]
    with pytest.raises(InputError, match="tau_core"):
        joint_representation(mid, final, tau_core=1.5)


def test_hough_finds_drawn_lines():
    img = np.zeros((256, 256, 3), dtype=np.uint8)
    cv2.rectangle(img, (40, 60), (200, 180), (255, 255, 255), 3)  # two horizontal, two vertical edges
    lm = hough_line_map(img, 128, 128)
    assert lm.image.shape == (128, 128, 3) and lm.count >= 4
    seg = lm.segments.astype(float)
    horizontal = seg[np.abs(seg[:, 1] - seg[:, 3]) <= 1]
    vertical = seg[np.abs(seg[:, 0] - seg[:, 2]) <= 1]
    # the rectangle at half scale: y = 30 and 90, x = 20 and 100, within the 3-px stroke
    assert any(abs(h[1] - 30) <= 2 for h in horizontal) and any(abs(h[1] - 90) <= 2 for h in horizontal)
    assert any(abs(v[0] - 20) <= 2 for v in vertical) and any(abs(v[0] - 100) <= 2 for v in vertical)
    assert set(np.unique(lm.image)) == {0, 255}  # white on black
    assert (lm.image > 0).mean() < 0.1  # thin lines


def test_image_without_lines_still_generates_and_says_so(tiny):
    blank = np.full((64, 64, 3), 128, dtype=np.uint8)
    g = generate_goal(tiny, "apple, plate", ["apple"], mode="6dof", image=blank, steps=2, height=64, width=64)
    assert g.line_map.count == 0 and not g.line_map.image.any()
    assert g.image.shape == (64, 64, 3)
    assert any("no lines" in w for w in g.warnings)


def test_6dof_needs_the_image(tiny):
    with pytest.raises(InputError) as err:
        generate_goal(tiny, "apple", ["apple"], mode="6dof", steps=2, height=64, width=64)
    assert err.value.field == "image"
