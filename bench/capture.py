"""Generation with capture against plain diffusers without capture, side by side.

Same model, size, steps and seed; runs alternate so drift in machine load hits both. Prints the
median time ratio (target <= 1.10) and peak memory (CUDA allocator peak on a GPU; on a CPU the
capture store's own peak, the only memory capture adds).

    python bench/capture.py                                  # tiny preset, 256 px, 50 steps
    python bench/capture.py --model sd15-random --size 512   # SD 1.5's architecture (GPU)
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from paca.attention import AttentionStore, capture_cross_attention, map_words_to_tokens
from paca.attention.capture import default_record_steps
from paca.models import ModelSpec, load_models

PROMPT = "apple, orange, plate"
OBJECTS = ["apple", "orange", "plate"]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="tiny")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    models = load_models(ModelSpec(model=args.model, device=args.device), controlnet=False, depth=False)
    pipe, cuda = models.sd, models.device.type == "cuda"
    f = models.vae_scale_factor
    words = map_words_to_tokens(pipe.tokenizer, PROMPT, OBJECTS)

    def sync() -> None:
        if cuda:
            torch.cuda.synchronize()

    def run(capture: bool) -> tuple[float, int]:
        store = AttentionStore(words, default_record_steps(args.steps), (args.size // f, args.size // f),
                               (args.size, args.size), cfg=True)
        kwargs = dict(num_inference_steps=args.steps, guidance_scale=7.5, height=args.size, width=args.size,
                      generator=torch.Generator("cpu").manual_seed(0), output_type="np")
        if cuda:
            torch.cuda.reset_peak_memory_stats()
        sync()
        t0 = time.perf_counter()
        with torch.inference_mode():
            if capture:
                with capture_cross_attention(pipe.unet, store):
                    pipe(PROMPT, callback_on_step_end=store.on_step_end, **kwargs)
            else:
                pipe(PROMPT, **kwargs)
        sync()
        elapsed = time.perf_counter() - t0
        peak = torch.cuda.max_memory_allocated() if cuda else store.peak_bytes
        return elapsed, peak

    run(False)  # warm-up: kernels, allocator, caches
    run(True)
    plain, captured, mem_plain, mem_cap = [], [], 0, 0
    for _ in range(args.repeats):
        t, m = run(False)
        plain.append(t)
        mem_plain = max(mem_plain, m)
        t, m = run(True)
        captured.append(t)
        mem_cap = max(mem_cap, m)
    tp, tc = statistics.median(plain), statistics.median(captured)
    device = torch.cuda.get_device_name() if cuda else "cpu"
    print(f"model={args.model} device={device} dtype={models.info['dtype']} size={args.size} "
          f"steps={args.steps} repeats={args.repeats}")
    print(f"plain diffusers     : {tp:8.3f} s  (runs: {', '.join(f'{t:.3f}' for t in plain)})")
    print(f"with capture (PACA) : {tc:8.3f} s  (runs: {', '.join(f'{t:.3f}' for t in captured)})")
    print(f"time ratio          : {tc / tp:8.3f}  (target <= 1.10)")
    if cuda:
        print(f"peak CUDA memory    : plain {mem_plain / 2**20:.1f} MiB, capture {mem_cap / 2**20:.1f} MiB, "
              f"ratio {mem_cap / mem_plain:.3f}")
    else:
        print(f"capture store peak  : {mem_cap / 2**20:.2f} MiB (objects x H x W x 2 maps, float32)")


if __name__ == "__main__":
    main()
