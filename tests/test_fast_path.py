"""The GPU fast path: fp16, channels_last, SDPA outside the recorded layers, torch.compile that capture
survives, warm batch sizes. The CPU tests check the logic with the `eager` backend; the CUDA ones the
real thing."""

import numpy as np
import pytest
import torch
from diffusers.models.attention_processor import AttnProcessor2_0

from paca.batching import StepScheduler, run_programs
from paca.goal import goal_program
from paca.models import ModelSpec, load_models
from paca.real import real_program

PROMPT = "apple, orange"
OBJECTS = ["apple", "orange"]


def rgb(size: int = 64) -> np.ndarray:
    x = np.full((size, size, 3), 110, dtype=np.uint8)
    x[8:28, 8:40] = (220, 40, 40)
    x[36:58, 20:44] = (250, 160, 0)
    return x


def programs(models, steps=6, size=64):
    return [goal_program(models, PROMPT, OBJECTS, seed=1, steps=steps, image=rgb(size)),
            goal_program(models, "cup", ["cup"], seed=2, steps=steps, image=rgb(size), mode="6dof"),
            real_program(models, rgb(size), PROMPT, OBJECTS, steps=steps)]


def image_of(r) -> np.ndarray:
    return r.image if hasattr(r, "image") else r.reconstruction


def run_counting(models, backend, steps=6, size=64):
    scheduler = StepScheduler(models, max_batch=8, compile_backend=backend)
    compiled_rows = []
    if scheduler.fast_unet is not None:
        fast = scheduler.fast_unet

        def counting(latents, *args, **kwargs):
            compiled_rows.append(latents.shape[0])
            return fast(latents, *args, **kwargs)

        scheduler.fast_unet = counting
    ticks = []
    scheduler.on_tick = ticks.append
    tasks = [scheduler.submit(p) for p in programs(models, steps, size)]
    scheduler.run()
    assert all(t.error is None for t in tasks), [t.error for t in tasks]
    return [t.result for t in tasks], ticks, compiled_rows


def assert_close(eager, compiled, pixel_tol=1, map_tol=1e-3):
    for a, b in zip(eager, compiled, strict=True):
        assert np.abs(image_of(a).astype(int) - image_of(b)).max() <= pixel_tol
        for word, rep in a.objects.items():
            assert np.abs(rep.mid - b.objects[word].mid).max() < map_tol


def test_every_attention_layer_runs_sdpa_outside_capture(tiny):
    for module in (tiny.sd.unet, tiny.controlnet.controlnet):
        assert all(type(p) is AttnProcessor2_0 for p in module.attn_processors.values())


def test_compiled_ticks_skip_recorded_steps_and_pad_to_warm_sizes(tiny):
    eager, _, _ = run_counting(tiny, None, steps=4)
    compiled, ticks, rows = run_counting(tiny, "eager", steps=4)
    assert_close(eager, compiled)
    recorded = [t for t in ticks if t.recorded]
    assert len(recorded) == 4  # two recorded steps each for the two goals (sharing ticks) and the reconstruction
    assert len(rows) == len(ticks) - len(recorded)  # every other tick ran the compiled module
    assert set(rows) <= {1, 2, 4, 8}  # 5 rows are padded to 8: one compiled graph per warm size
    assert StepScheduler(tiny, max_batch=6, compile_backend="eager").bucket(5) == 6


def test_warm_covers_every_batch_size_ticks_use(tiny):
    assert StepScheduler(tiny, max_batch=8, compile_backend="eager").warm_sizes() == [1, 2, 4, 8]
    assert StepScheduler(tiny, max_batch=6, compile_backend="eager").warm_sizes() == [1, 2, 4, 6]
    assert StepScheduler(tiny, max_batch=1).warm((8, 8), control=True) == [1]
    assert StepScheduler(tiny, max_batch=8).warm((8, 8), control=True) == [1, 2, 8]


@pytest.mark.gpu
def test_cuda_loads_fp16_channels_last_with_sdpa():
    m = load_models(ModelSpec(model="tiny", device="cuda"), depth=False)
    assert m.dtype == torch.float16
    for module in (m.sd.unet, m.controlnet.controlnet):
        assert module.conv_in.weight.is_contiguous(memory_format=torch.channels_last)
        assert all(type(p) is AttnProcessor2_0 for p in module.attn_processors.values())


@pytest.mark.gpu
def test_cuda_batched_equals_alone():
    m = load_models(ModelSpec(model="tiny", device="cuda"), depth=False)
    alone = [run_programs(m, [p])[0] for p in programs(m)]
    together = run_programs(m, programs(m))
    assert_close(alone, together, pixel_tol=2, map_tol=2e-2)


@pytest.mark.gpu
def test_cuda_compile_survives_capture_and_warms_once():
    import torch._dynamo

    m = load_models(ModelSpec(model="tiny", device="cuda"), depth=False)
    eager, _, _ = run_counting(m, None)
    s = StepScheduler(m, max_batch=2, compile_backend="inductor")  # sizes 1 and 2: four graphs
    s.warm((8, 8), control=True)
    graphs = torch._dynamo.utils.counters["stats"]["unique_graphs"]
    tasks = [s.submit(p) for p in programs(m)]
    s.run()
    assert all(t.error is None for t in tasks), [t.error for t in tasks]
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] == graphs  # warm-up compiled every size
    assert_close(eager, [t.result for t in tasks], pixel_tol=3, map_tol=2e-2)
