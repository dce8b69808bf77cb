"""DDIM schedules and the eta = 0 update for rows at different timesteps.

diffusers' schedulers step one timestep for the whole batch; a batch of the step scheduler holds rows
of different jobs, each at its own timestep of its own schedule (step counts differ), forward or
inverse. The update below is `DDIMScheduler.step` with eta = 0 and `DDIMInverseScheduler.step`, the
same formula with each row's own pair of alphas (`tests/test_batching.py` compares them step by step).
Schedules are read off diffusers' own schedulers, so spacing, offsets and betas are theirs.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from diffusers import DDIMInverseScheduler, DDIMScheduler

PREDICTION_TYPES = ("epsilon", "sample", "v_prediction")


@dataclass(frozen=True)
class Schedule:
    """One job's timesteps and, per step, the cumulative alpha it steps from and the one it steps to."""

    timesteps: tuple[int, ...]
    alpha_from: tuple[float, ...]
    alpha_to: tuple[float, ...]
    prediction_type: str = "epsilon"
    clip_range: float | None = None  # the scheduler's clip_sample_range when clip_sample is on

    def __len__(self) -> int:
        return len(self.timesteps)


def _check(config) -> None:
    if config.prediction_type not in PREDICTION_TYPES:
        raise ValueError(f"prediction_type {config.prediction_type!r} is not one of {PREDICTION_TYPES}")
    if config.get("thresholding", False):
        raise ValueError("dynamic thresholding is not supported by the step scheduler; use clip_sample")


def forward_schedule(config, steps: int) -> Schedule:
    """The denoising schedule of `DDIMScheduler.from_config(config)` over `steps` steps."""
    s = DDIMScheduler.from_config(config)
    _check(s.config)
    s.set_timesteps(steps)
    ratio = s.config.num_train_timesteps // s.num_inference_steps
    ts = [int(t) for t in s.timesteps]
    a_to = [float(s.alphas_cumprod[t - ratio]) if t - ratio >= 0 else float(s.final_alpha_cumprod) for t in ts]
    return Schedule(tuple(ts), tuple(float(s.alphas_cumprod[t]) for t in ts), tuple(a_to),
                    s.config.prediction_type, s.config.clip_sample_range if s.config.clip_sample else None)


def inverse_scheduler(forward, steps: int) -> DDIMInverseScheduler:
    """An inverse scheduler whose timesteps are exactly the forward ones reversed.

    Built from the forward config so `steps_offset`, spacing and betas carry over: a default
    DDIMInverseScheduler has `steps_offset=0` and would invert along [0, 20, ...] while SD 1.x
    denoises along [..., 21, 1], leaving every step off by one timestep. `forward` is a scheduler
    or its config; a scheduler given is left with `steps` set.
    """
    config = getattr(forward, "config", forward)
    if not hasattr(forward, "set_timesteps"):
        forward = DDIMScheduler.from_config(config)
    inverse = DDIMInverseScheduler.from_config(config)
    inverse.set_timesteps(steps)
    forward.set_timesteps(steps)
    if not torch.equal(inverse.timesteps.cpu(), forward.timesteps.cpu().flip(0)):
        raise RuntimeError(f"inverse timesteps {inverse.timesteps.tolist()} do not mirror the forward "
                           f"timesteps {forward.timesteps.tolist()}")
    return inverse


def inverse_schedule(config, steps: int) -> Schedule:
    """The inversion schedule of `DDIMInverseScheduler.step`, mirroring the forward one (`inverse_scheduler`)."""
    inv = inverse_scheduler(config, steps)
    _check(inv.config)
    ratio = inv.config.num_train_timesteps // inv.num_inference_steps
    ts = [int(t) for t in inv.timesteps]
    last = inv.config.num_train_timesteps - 1
    a_from = [float(inv.alphas_cumprod[min(t - ratio, last)]) if t - ratio >= 0 else float(inv.initial_alpha_cumprod)
              for t in ts]
    return Schedule(tuple(ts), tuple(a_from), tuple(float(inv.alphas_cumprod[t]) for t in ts),
                    inv.config.prediction_type, inv.config.clip_sample_range if inv.config.clip_sample else None)


def ddim_update(sample: torch.Tensor, model_output: torch.Tensor, alpha_from: torch.Tensor,
                alpha_to: torch.Tensor, prediction_type: str = "epsilon",
                clip_range: float | None = None) -> torch.Tensor:
    """x at `alpha_to` from x at `alpha_from` and the model's output, per row (alphas: (B,) float32).

    Written as diffusers writes it, operation for operation, so a row gives the bits `step` gives.
    """
    shape = (-1,) + (1,) * (sample.ndim - 1)
    alpha_prod_t = alpha_from.to(sample.device).view(shape)
    alpha_prod_t_prev = alpha_to.to(sample.device).view(shape)
    beta_prod_t = 1 - alpha_prod_t
    if prediction_type == "epsilon":
        pred_original_sample = (sample - beta_prod_t ** (0.5) * model_output) / alpha_prod_t ** (0.5)
        pred_epsilon = model_output
    elif prediction_type == "sample":
        pred_original_sample = model_output
        pred_epsilon = (sample - alpha_prod_t ** (0.5) * pred_original_sample) / beta_prod_t ** (0.5)
    elif prediction_type == "v_prediction":
        pred_original_sample = (alpha_prod_t**0.5) * sample - (beta_prod_t**0.5) * model_output
        pred_epsilon = (alpha_prod_t**0.5) * model_output + (beta_prod_t**0.5) * sample
    else:
        raise ValueError(f"prediction_type {prediction_type!r} is not one of {PREDICTION_TYPES}")
    if clip_range is not None:
        pred_original_sample = pred_original_sample.clamp(-clip_range, clip_range)
    pred_sample_direction = (1 - alpha_prod_t_prev) ** (0.5) * pred_epsilon
    prev_sample = alpha_prod_t_prev ** (0.5) * pred_original_sample + pred_sample_direction
    return prev_sample.to(sample.dtype)
