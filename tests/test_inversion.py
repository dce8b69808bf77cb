import numpy as np
import pytest
import torch
from diffusers import DDIMInverseScheduler

from paca.errors import InputError
from paca.models.presets import sd_scheduler
from paca.real import encode_image, inverse_scheduler, invert_real, psnr
from paca.real.inversion import ddim_invert

PROMPT = "apple, orange, plate"


def scene(size: int = 64) -> np.ndarray:
    rgb = np.full((size, size, 3), 110, dtype=np.uint8)
    rgb[8:28, 8:40] = (220, 40, 40)
    rgb[36:58, 20:44] = (250, 160, 0)
    return rgb


@pytest.mark.parametrize("steps", [10, 50])
def test_inverse_timesteps_are_forward_reversed(steps):
    forward = sd_scheduler()
    inverse = inverse_scheduler(forward, steps)
    assert inverse.timesteps.tolist() == forward.timesteps.flip(0).tolist()
    assert forward.timesteps[-1] == 1  # SD's steps_offset=1
    # the pitfall the explicit configuration avoids: a default inverse scheduler is off by one
    naive = DDIMInverseScheduler(beta_schedule="scaled_linear", beta_start=0.00085, beta_end=0.012)
    naive.set_timesteps(steps)
    assert naive.timesteps.tolist() != forward.timesteps.flip(0).tolist()


def test_inversion_is_deterministic_and_moves_to_noise(tiny):
    z0 = encode_image(tiny, scene())
    emb, _ = tiny.sd.encode_prompt(PROMPT, tiny.device, 1, do_classifier_free_guidance=False)
    with torch.inference_mode():
        a = ddim_invert(tiny, "3dof", z0, emb, 10)
        b = ddim_invert(tiny, "3dof", z0, emb, 10)
    assert torch.equal(a, b)
    assert a.shape == z0.shape == (1, 4, 8, 8)
    assert not torch.allclose(a, z0)


def test_latent_is_the_scaled_mean(tiny):
    x = torch.from_numpy(scene()).permute(2, 0, 1)[None].float() / 127.5 - 1.0
    expected = tiny.sd.vae.encode(x).latent_dist.mean * tiny.sd.vae.config.scaling_factor
    assert torch.allclose(encode_image(tiny, scene()), expected, atol=1e-4)


@pytest.mark.parametrize("mode", ["3dof", "6dof"])
def test_invert_real_gives_representations_and_psnr(tiny, mode):
    r = invert_real(tiny, scene(), PROMPT, ["apple", "orange", "plate"], mode=mode, steps=6)
    assert r.reconstruction.shape == (64, 64, 3)
    assert set(r.objects) == {"apple", "orange", "plate"}
    assert r.psnr == pytest.approx(psnr(scene(), r.reconstruction))
    assert 0 < r.psnr < 100
    assert (r.line_map is not None) == (mode == "6dof")
    again = invert_real(tiny, scene(), PROMPT, ["apple", "orange", "plate"], mode=mode, steps=6)
    assert np.array_equal(again.reconstruction, r.reconstruction)


def test_psnr_known_value():
    a = np.zeros((4, 4, 3), dtype=np.uint8)
    b = a.copy()
    b[...] = 255
    assert psnr(a, b) == pytest.approx(0.0)
    b[...] = 1
    assert psnr(a, b) == pytest.approx(20 * np.log10(255))
    assert psnr(a, a) == float("inf")


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [(dict(image=np.zeros((8, 64, 3), np.uint8)), "image.height"), (dict(work_size=60), "work_size"),
     (dict(steps=1), "steps"), (dict(mode="2dof"), "mode"), (dict(objects=["fork"]), "objects[0]")],
)
def test_invert_argument_errors(tiny, kwargs, field):
    args = dict(image=scene(), prompt=PROMPT, objects=["apple"], steps=4) | kwargs
    with pytest.raises(InputError) as err:
        invert_real(tiny, **args)
    assert err.value.field == field
