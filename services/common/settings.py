"""Settings from the environment (pydantic-settings), `PACA_` prefix, one class per service."""

from __future__ import annotations

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from paca.batching import MAX_BATCH
from paca.limits import MAX_COST
from paca.models import ModelSpec
from proto.http import Fit


class ServiceSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="PACA_", extra="ignore", populate_by_name=True)

    host: str = "127.0.0.1"
    port: int = 8000
    log_level: str = "info"
    api_key: str | None = Field(None, description="when set, every route but /healthz and /readyz needs "
                                "`Authorization: Bearer <key>` (one key per site: the orchestrator passes it on)")
    protect_metrics: bool = Field(True, description="/metrics needs the API key too (0: open, for a scraper that "
                                  "sends no credentials)")
    max_body_bytes: int = Field(128 * 2**20, ge=1024, description="largest request body; refused (413) before "
                                                                   "it is read")
    max_cost: float = Field(MAX_COST, gt=0, description="megapixel-steps one request may ask for "
                                                        "(goal attempts and passes x steps x work_size^2)")


class ModelServiceSettings(ServiceSettings):
    """A GPU service: which weights, where they run, and how much work it accepts."""

    model: str = Field("toy", description="'toy' (trained here), 'tiny' or 'sd15-random' (random weights), "
                                          "a hub id or a local folder")
    controlnet_model: str | None = None
    depth_model: str | None = None
    device: str = "auto"
    dtype: str = "auto"
    weights_seed: int = 0
    queue_size: int = Field(4, ge=0, description="requests waiting beyond the max_batch rows that run together")
    max_batch: int = Field(MAX_BATCH, ge=1, description="rows per UNet call of the step scheduler "
                                                         "(a goal takes 2, an inversion 1); 1 runs one request "
                                                         "at a time")
    compile: bool = Field(False, description="torch.compile the UNet (steps that record attention stay eager)")
    compile_backend: str = "inductor"
    request_timeout_s: float = Field(300.0, gt=0)
    max_side: int = Field(1024, ge=64, description="largest working size a request may ask for")
    work_size: int | None = Field(None, gt=0, description="side the model runs at; default its native size")
    fit: Fit = Field("crop", description="how a frame becomes the working square")
    warmup: bool = True

    def model_spec(self) -> ModelSpec:
        return ModelSpec(model=self.model, controlnet=self.controlnet_model, depth=self.depth_model,
                         device=self.device, dtype=self.dtype, seed=self.weights_seed)
