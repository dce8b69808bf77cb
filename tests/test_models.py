import numpy as np
import pytest
import torch

from paca.goal import generate_goal
from paca.models import ModelSpec, load_models
from paca.models.device import resolve_device, resolve_dtype


def test_tiny_keeps_sd_shape(tiny):
    unet, vae, text = tiny.sd.unet, tiny.sd.vae, tiny.sd.text_encoder
    assert unet.config.in_channels == 4 and vae.config.latent_channels == 4
    assert tiny.vae_scale_factor == 8
    assert text.config.max_position_embeddings == 77 == tiny.sd.tokenizer.model_max_length
    assert unet.config.cross_attention_dim == text.config.hidden_size
    # cross-attention at three resolutions: down blocks 0..2 and the up blocks mirroring them
    assert unet.config.down_block_types[:3] == ("CrossAttnDownBlock2D",) * 3
    assert unet.config.mid_block_type == "UNetMidBlock2DCrossAttn"


@pytest.mark.parametrize("size", [128, 512])
def test_tiny_runs_at_small_and_full_size(tiny, size):
    g = generate_goal(tiny, "apple, plate", ["apple", "plate"], steps=2, height=size, width=size)
    assert g.image.shape == (size, size, 3)
    assert g.objects["apple"].region.shape == (size, size)


def test_same_seed_same_bytes_other_seed_other_image(tiny):
    a = generate_goal(tiny, "apple, plate", ["apple"], seed=7, steps=3, height=64, width=64).image
    b = generate_goal(tiny, "apple, plate", ["apple"], seed=7, steps=3, height=64, width=64).image
    c = generate_goal(tiny, "apple, plate", ["apple"], seed=8, steps=3, height=64, width=64).image
    assert a.tobytes() == b.tobytes()
    assert not np.array_equal(a, c)


def test_presets_are_seeded():
    a = load_models(ModelSpec(model="tiny", device="cpu"), controlnet=False, depth=False)
    b = load_models(ModelSpec(model="tiny", device="cpu"), controlnet=False, depth=False)
    c = load_models(ModelSpec(model="tiny", device="cpu", seed=1), controlnet=False, depth=False)
    wa, wb, wc = (next(m.sd.unet.parameters()) for m in (a, b, c))
    assert torch.equal(wa, wb) and not torch.equal(wa, wc)


def test_local_folder_loads_through_from_pretrained(tiny, tmp_path):
    """The real-weights path, offline: save the tiny preset in diffusers format and load it back."""
    tiny.sd.save_pretrained(tmp_path / "sd")
    tiny.controlnet.controlnet.save_pretrained(tmp_path / "cn")
    spec = ModelSpec(model=str(tmp_path / "sd"), controlnet=str(tmp_path / "cn"), depth="tiny", device="cpu")
    loaded = load_models(spec, depth=False)
    assert loaded.info["model"] == str(tmp_path / "sd")
    pairs = [(getattr(tiny.sd, n), getattr(loaded.sd, n)) for n in ("unet", "vae", "text_encoder")]
    for saved, read in [*pairs, (tiny.controlnet.controlnet, loaded.controlnet.controlnet)]:
        a_state, b_state = saved.state_dict(), read.state_dict()
        assert a_state.keys() == b_state.keys() and all(torch.equal(a_state[k], b_state[k]) for k in a_state)
    rgb = np.full((64, 64, 3), 90, dtype=np.uint8)
    rgb[16:48, 30:34] = 255
    for mode in ("3dof", "6dof"):
        a = generate_goal(tiny, "apple, plate", ["apple"], mode=mode, image=rgb, steps=3, height=64, width=64)
        b = generate_goal(loaded, "apple, plate", ["apple"], mode=mode, image=rgb, steps=3, height=64, width=64)
        # Same weights, same seed: the same picture up to float rounding (weights read from a file may sit
        # at other addresses, and one CPU kernel can then sum in another order: a level on a few pixels).
        diff = np.abs(a.image.astype(int) - b.image.astype(int))
        changed = np.count_nonzero(diff)
        assert diff.max() <= 1 and changed <= diff.size // 1000, (mode, diff.max(), changed)


def test_goal_depth_is_relative(tiny):
    g = generate_goal(tiny, "apple, plate", ["apple"], steps=2, height=64, width=64, depth=True)
    assert g.depth.shape == (64, 64) and g.depth.dtype == np.float32
    assert 0.0 <= g.depth.min() <= g.depth.max() <= 1.0


def test_device_and_dtype_resolution():
    assert resolve_device("cpu").type == "cpu"
    assert resolve_dtype("auto", torch.device("cpu")) == torch.float32
    assert resolve_dtype("auto", torch.device("cuda")) == torch.float16
    assert resolve_dtype("bf16", torch.device("cpu")) == torch.bfloat16
    with pytest.raises(ValueError, match="dtype"):
        resolve_dtype("int3", torch.device("cpu"))
    with pytest.raises(ValueError, match="device"):
        resolve_device("tpu-ish")


@pytest.mark.gpu
def test_cuda_fp16_generation():
    m = load_models(ModelSpec(model="tiny", device="cuda"), depth=False)
    assert m.dtype == torch.float16
    g = generate_goal(m, "apple, plate", ["apple"], steps=4, height=128, width=128)
    assert g.image.shape == (128, 128, 3) and g.objects["apple"].mid.max() == pytest.approx(1.0)
