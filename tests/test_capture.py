import numpy as np
import pytest
import torch
from diffusers.models.attention_processor import AttnProcessor2_0

from paca.attention import AttentionStore, CrossAttentionCapture, capture_cross_attention
from paca.attention.capture import default_record_steps
from paca.attention.tokens import WordTokens
from paca.denoise import CaptureOptions, denoise_with_capture, to_uint8

PROMPT = "apple, orange, plate"
OBJECTS = ["apple", "orange", "plate"]


def test_only_cross_attention_is_swapped_and_restored(tiny):
    unet = tiny.sd.unet
    store = AttentionStore([WordTokens("apple", (1,), 1)], [0, 1], (16, 16), (128, 128), cfg=False)
    with capture_cross_attention(unet, store):
        procs = unet.attn_processors
        cross = {n: p for n, p in procs.items() if n.endswith("attn2.processor")}
        selfa = {n: p for n, p in procs.items() if n.endswith("attn1.processor")}
        assert len(cross) == len(selfa) > 0
        assert all(isinstance(p, CrossAttentionCapture) for p in cross.values())
        assert all(type(p) is AttnProcessor2_0 for p in selfa.values())  # SDPA kept
        # cross-attention in down, mid and up blocks
        assert {n.split(".")[0] for n in cross} == {"down_blocks", "mid_block", "up_blocks"}
    assert all(type(p) is AttnProcessor2_0 for p in unet.attn_processors.values())


def _probs(batch_rows: list[float], heads: int, queries: int, text: int = 77) -> torch.Tensor:
    """Attention probabilities whose token-1 column is a constant per batch row."""
    p = torch.zeros(len(batch_rows), heads, queries, text)
    for b, v in enumerate(batch_rows):
        p[b, :, :, 1] = torch.linspace(0, v, queries)
    return p.reshape(len(batch_rows) * heads, queries, text)


def test_cfg_takes_the_conditional_half():
    words = [WordTokens("apple", (1,), 1)]
    store = AttentionStore(words, [0], (8, 8), (8, 8), cfg=True, layer_factors=(1,))
    store.start()
    store.add(_probs([5.0, 1.0], heads=2, queries=64), batch=2, heads=2, factor=1)  # [uncond, cond]
    store.end_step(0)
    assert store.maps[0].shape == (1, 1, 8, 8)
    assert float(store.maps[0].max()) == pytest.approx(1.0)  # the cond row, not 5.0 or the mean 3.0


def test_without_cfg_the_batch_is_the_conditional_branch():
    words = [WordTokens("apple", (1,), 1)]
    store = AttentionStore(words, [0], (8, 8), (8, 8), cfg=False, layer_factors=(1,))
    store.start()
    store.add(_probs([2.0], heads=4, queries=64), batch=1, heads=4, factor=1)
    store.end_step(0)
    assert store.maps[0].shape == (1, 1, 8, 8)
    assert float(store.maps[0].max()) == pytest.approx(2.0)
    with pytest.raises(RuntimeError, match="even batch"):
        bad = AttentionStore(words, [0], (8, 8), (8, 8), cfg=True, layer_factors=(1,))
        bad.start()
        bad.add(_probs([1.0], heads=1, queries=64), batch=1, heads=1, factor=1)


def test_multi_token_word_is_the_mean_of_its_tokens():
    store = AttentionStore([WordTokens("pineapple", (1, 2), 1)], [0], (4, 4), (4, 4), cfg=False,
                           layer_factors=(1,))
    store.start()
    p = torch.zeros(1, 16, 77)
    p[..., 1], p[..., 2] = 0.2, 0.6
    store.add(p, batch=1, heads=1, factor=1)
    store.end_step(0)
    assert torch.allclose(store.maps[0], torch.full((1, 1, 4, 4), 0.4))


def _run(tiny, steps, size=128, factors=(2, 4), guidance=7.5):
    return denoise_with_capture(tiny, "3dof", PROMPT, OBJECTS, steps=steps, guidance_scale=guidance,
                                height=size, width=size, generator=torch.Generator().manual_seed(3),
                                capture=CaptureOptions(layer_factors=factors))


def test_maps_have_image_size_and_unit_range(tiny):
    image, reps = _run(tiny, steps=6)
    assert image.shape == (128, 128, 3) and image.dtype == np.uint8
    assert list(reps) == OBJECTS
    for rep in reps.values():
        for m in (rep.mid, rep.final):
            assert m.shape == (128, 128)
            assert m.min() == pytest.approx(0.0) and m.max() == pytest.approx(1.0)
        assert np.array_equal(rep.region, rep.mid >= 0.3)
        assert np.array_equal(rep.core, rep.final >= 0.9)


def test_capture_does_not_change_the_image(tiny):
    captured, _ = _run(tiny, steps=6)
    plain = tiny.sd(PROMPT, num_inference_steps=6, guidance_scale=7.5, height=128, width=128,
                    generator=torch.Generator().manual_seed(3), output_type="np").images[0]
    assert np.array_equal(captured, to_uint8(plain))


def _record(tiny, steps, factors, guidance=7.5):
    """Run with a store we keep, to look at what it held."""
    from paca.attention import map_words_to_tokens

    words = map_words_to_tokens(tiny.sd.tokenizer, PROMPT, OBJECTS)
    store = AttentionStore(words, default_record_steps(steps), (16, 16), (128, 128), cfg=guidance > 1,
                           layer_factors=factors)
    with torch.inference_mode(), capture_cross_attention(tiny.sd.unet, store):
        tiny.sd(PROMPT, num_inference_steps=steps, guidance_scale=guidance, height=128, width=128,
                generator=torch.Generator().manual_seed(0), callback_on_step_end=store.on_step_end)
    return store


def test_records_only_requested_steps_and_layers(tiny):
    store = _record(tiny, steps=6, factors=(2, 4))
    assert sorted(store.maps) == [3, 5]
    # tiny: cross-attention at latent/2 (one down, two up layers) and /4 (one down, two up layers)
    assert store.layers_seen == {3: 6, 5: 6}
    only_half = _record(tiny, steps=6, factors=(2,))
    assert only_half.layers_seen == {3: 3, 5: 3}


def test_memory_is_objects_by_pixels_whatever_steps_layers_or_cfg(tiny):
    expected = 2 * len(OBJECTS) * 128 * 128 * 4  # two recorded maps, float32, one image
    peaks = {(s, f, g): _record(tiny, s, f, g).peak_bytes
             for s, f, g in [(4, (2,), 7.5), (12, (2, 4), 7.5), (12, (1, 2, 4, 8), 1.0)]}
    assert set(peaks.values()) == {expected}, peaks


@pytest.mark.parametrize(("height", "width"), [(72, 72), (72, 136)])
def test_sides_that_do_not_halve_evenly_record_every_layer(tiny, height, width):
    """A 9x17 latent: the UNet rounds each downsampling up (9 -> 5 -> 3), the capture must follow."""
    from paca.attention import map_words_to_tokens

    words = map_words_to_tokens(tiny.sd.tokenizer, PROMPT, OBJECTS)
    store = AttentionStore(words, (1, 2), (height // 8, width // 8), (height, width), cfg=True)
    with torch.inference_mode(), capture_cross_attention(tiny.sd.unet, store):
        tiny.sd(PROMPT, num_inference_steps=3, height=height, width=width, callback_on_step_end=store.on_step_end,
                generator=torch.Generator().manual_seed(0))
    assert store.layers_seen == {1: 6, 2: 6}
    assert store.normalized(2).shape == (1, 3, height, width)
