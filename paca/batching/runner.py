"""The model runner: one batched denoising step of the jobs the policy chose, in one UNet call.

It owns the tensors: it stacks every job's rows (latents, per-row timesteps, text embeddings, control
images for the rows that carry a condition), runs the eager UNet with the capture processors of the
jobs that record this step, else the compiled one padded to a warm batch size, then splits the output
per job, applies each job's CFG and its DDIM update. It decides nothing about which jobs run (that is
`paca.batching.policy`'s) and knows no program (that is the scheduler's). Not thread-safe, as the
scheduler that holds it.
"""

from __future__ import annotations

from contextlib import nullcontext

import torch

from paca.attention.capture import capture_cross_attention
from paca.batching.ddim import ddim_update
from paca.batching.jobs import DenoiseJob
from paca.models import Models


class UNetRunner:
    def __init__(self, models: Models, max_batch: int, compile_backend: str | None = None) -> None:
        self.models = models
        self.max_batch = max_batch
        self.unet = models.sd.unet
        # Ticks that record run the eager module with capture processors swapped in; the others run the
        # compiled one at padded batch sizes (powers of two), so it compiles once per size.
        self.fast_unet = torch.compile(self.unet, backend=compile_backend, dynamic=False) if compile_backend else None

    def step(self, jobs: list[DenoiseJob]) -> bool:
        """One UNet call for every row of `jobs` and one DDIM update each; whether capture ran in it."""
        device = self.models.device
        starts, n = [], 0
        for job in jobs:
            starts.append(n)
            n += job.rows
        spans = list(zip(jobs, starts, strict=True))
        latents = torch.cat([j.latents.expand(j.rows, *j.latents.shape[1:]) for j in jobs])
        timesteps = torch.tensor([j.timestep for j in jobs for _ in range(j.rows)], device=device)
        embeds = torch.cat([j.embeds for j in jobs])
        recorders = [(j.store, slice(s, s + j.rows)) for j, s in spans if j.records_now]
        controlled = [r for j, s in spans if j.control is not None for r in range(s, s + j.rows)]
        controls = [j.control.expand(j.rows, *j.control.shape[1:]) for j in jobs if j.control is not None]
        if recorders or self.fast_unet is None:
            residuals = self._residuals(latents, timesteps, embeds, controlled, controls)
            with capture_cross_attention(self.unet, recorders) if recorders else nullcontext():
                out = self.unet(latents, timesteps, encoder_hidden_states=embeds, return_dict=False, **residuals)[0]
        else:
            out = self._compiled(latents, timesteps, embeds, controlled, controls)
        for job, s in spans:
            job.steps_batched.append(n)
            eps = out[s:s + job.rows]
            if job.cfg:
                uncond, cond = eps.chunk(2)
                eps = uncond + job.guidance_scale * (cond - uncond)
            sched, i = job.schedule, job.step
            job.latents = ddim_update(job.latents, eps, torch.tensor([sched.alpha_from[i]]),
                                      torch.tensor([sched.alpha_to[i]]), sched.prediction_type, sched.clip_range)
            if job.store is not None:
                job.store.end_step(i)
            job.step += 1
        return bool(recorders)

    def _residuals(self, latents: torch.Tensor, timesteps: torch.Tensor, embeds: torch.Tensor,
                   controlled: list[int], controls: list[torch.Tensor]) -> dict:
        """ControlNet residuals for the controlled rows, zeros for the rest (adding zero changes nothing)."""
        if not controlled:
            return {}
        cn = self.models.controlnet.controlnet
        control = torch.cat(controls)
        if len(controlled) == latents.shape[0]:
            down, mid = cn(latents, timesteps, encoder_hidden_states=embeds, controlnet_cond=control,
                           conditioning_scale=1.0, return_dict=False)
        else:
            idx = torch.tensor(controlled, device=latents.device)
            d, m = cn(latents[idx], timesteps[idx], encoder_hidden_states=embeds[idx], controlnet_cond=control,
                      conditioning_scale=1.0, return_dict=False)
            down = [r.new_zeros((latents.shape[0], *r.shape[1:])).index_copy_(0, idx, r) for r in d]
            mid = m.new_zeros((latents.shape[0], *m.shape[1:])).index_copy_(0, idx, m)
        return dict(down_block_additional_residuals=down, mid_block_additional_residual=mid)

    def bucket(self, rows: int) -> int:
        """The padded batch size the compiled UNet runs `rows` rows at."""
        size = 1
        while size < rows:
            size *= 2
        return max(rows, min(size, max(self.max_batch, rows)))

    def _compiled(self, latents, timesteps, embeds, controlled, controls) -> torch.Tensor:
        n = latents.shape[0]
        pad = self.bucket(n) - n
        if pad:  # repeat the first row; its outputs are dropped
            latents = torch.cat([latents, latents[:1].expand(pad, *latents.shape[1:])])
            timesteps = torch.cat([timesteps, timesteps[:1].expand(pad)])
            embeds = torch.cat([embeds, embeds[:1].expand(pad, *embeds.shape[1:])])
        residuals = self._residuals(latents, timesteps, embeds, controlled, controls)
        if hasattr(torch, "compiler") and latents.is_cuda:
            torch.compiler.cudagraph_mark_step_begin()
        return self.fast_unet(latents, timesteps, encoder_hidden_states=embeds, return_dict=False, **residuals)[0][:n]

    def warm_sizes(self) -> list[int]:
        """Every padded size when compiled (each is a graph); else the common ones (1, a CFG pair, full)."""
        if self.fast_unet is not None:
            return sorted({self.bucket(r) for r in range(1, self.max_batch + 1)})
        return sorted({1, min(2, self.max_batch), self.max_batch})

    def warm(self, latent_size: tuple[int, int], control: bool) -> list[int]:
        """One call at every batch size ticks will use, so none meets a cold kernel (or a compile) later."""
        sizes = self.warm_sizes()
        m = self.models
        dim = self.unet.config.cross_attention_dim
        with torch.inference_mode():
            for rows in sizes:
                latents = torch.zeros(rows, self.unet.config.in_channels, *latent_size, device=m.device, dtype=m.dtype)
                t = torch.full((rows,), 1, device=m.device)
                emb = torch.zeros(rows, 77, dim, device=m.device, dtype=m.dtype)
                for with_control in (False, True) if control else (False,):
                    f = m.vae_scale_factor
                    ctrl = [torch.zeros(rows, 3, latent_size[0] * f, latent_size[1] * f, device=m.device,
                                        dtype=m.dtype)] if with_control else []
                    rows_ctrl = list(range(rows)) if with_control else []
                    if self.fast_unet is not None:
                        self._compiled(latents, t, emb, rows_ctrl, ctrl)
                    res = self._residuals(latents, t, emb, rows_ctrl, ctrl)
                    self.unet(latents, t, encoder_hidden_states=emb, return_dict=False, **res)
        return sizes
