"""A denoising job: one latent walked along its own schedule, a row (or a CFG pair) of every batch it joins."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from paca.attention.capture import AttentionStore
from paca.batching.ddim import Schedule


@dataclass(eq=False)
class DenoiseJob:
    """What one UNet row needs, per step, besides the latent: its timestep, text and control.

    `embeds` is (1, L, D), or (2, L, D) ordered [uncond, cond] for classifier-free guidance, as
    diffusers orders it. `control` is the ControlNet condition (1, 3, H, W) of a 6-DoF job; both CFG
    rows get it. `store` records cross-attention at its steps. After the last step `latents` is the
    result (z_0 when denoising, z_T when inverting).
    """

    latents: torch.Tensor
    schedule: Schedule
    embeds: torch.Tensor
    guidance_scale: float = 1.0
    control: torch.Tensor | None = None
    store: AttentionStore | None = None
    kind: str = "denoise"  # what the job is for, in logs and metrics: generate, invert, reconstruct
    step: int = 0
    steps_batched: list[int] = field(default_factory=list)  # rows in each UNet call it took part in

    def __post_init__(self) -> None:
        if self.embeds.shape[0] != self.rows:
            raise ValueError(f"{self.rows} row(s) need {self.rows} text embedding(s), got {self.embeds.shape[0]}")
        if self.latents.shape[0] != 1:
            raise ValueError(f"a job is one latent, got a batch of {self.latents.shape[0]}")
        if self.store is not None:
            self.store.start()

    @property
    def cfg(self) -> bool:
        """diffusers runs classifier-free guidance exactly when guidance_scale > 1."""
        return self.guidance_scale > 1.0

    @property
    def rows(self) -> int:
        return 2 if self.cfg else 1

    @property
    def done(self) -> bool:
        return self.step >= len(self.schedule)

    @property
    def group(self) -> tuple:
        """Jobs batch together when their latents have one shape, dtype and device (text length too)."""
        return (tuple(self.latents.shape[1:]), self.latents.dtype, self.latents.device, tuple(self.embeds.shape[1:]))

    @property
    def timestep(self) -> int:
        return self.schedule.timesteps[self.step]

    @property
    def records_now(self) -> bool:
        return self.store is not None and self.step in self.store.record_steps

    def finish(self) -> None:
        if self.store is not None:
            self.store.stop()
