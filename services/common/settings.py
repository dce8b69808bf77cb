"""Settings from the environment (pydantic-settings), `PACA_` prefix, one class per service."""

from __future__ import annotations

from collections.abc import Mapping

from pydantic import AliasChoices, AliasPath, Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from paca.batching import MAX_BATCH
from paca.limits import MAX_COST
from paca.models import ModelSpec
from proto.http import Fit


class ServiceSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="PACA_", extra="ignore", populate_by_name=True)

    host: str = Field("127.0.0.1", description="address the HTTP server listens on (0.0.0.0: every interface, "
                      "as in a container)")
    port: int = Field(8000, description="HTTP port")
    log_level: str = Field("info", description="uvicorn's and the service's log level: debug, info, warning, "
                           "error")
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
    controlnet_model: str | None = Field(None, description="the line ControlNet of 6-DoF goals (hub id or folder); "
                                         "default: the model folder's controlnet/, else "
                                         "lllyasviel/control_v11p_sd15_mlsd (the presets carry their own)")
    depth_model: str | None = Field(None, description="the Marigold depth pipeline of 6-DoF goals (hub id or "
                                    "folder); default: the model folder's depth/, else prs-eth/marigold-depth-v1-1")
    device: str = Field("auto", description="auto (CUDA, else MPS, else CPU), cuda, cuda:N, mps or cpu")
    dtype: str = Field("auto", description="auto (fp16 on CUDA, fp32 elsewhere), float16 (fp16), bfloat16 "
                       "(bf16) or float32 (fp32)")
    weights_seed: int = Field(0, description="seed of the random weights of the tiny and sd15-random presets")
    queue_size: int = Field(4, ge=0, description="requests waiting beyond the max_batch rows that run together")
    max_batch: int = Field(MAX_BATCH, ge=1, description="rows per UNet call of the step scheduler "
                                                         "(a goal takes 2, an inversion 1); 1 runs one request "
                                                         "at a time")
    compile: bool = Field(False, description="torch.compile the UNet (steps that record attention stay eager)")
    compile_backend: str = Field("inductor", description="torch.compile's backend when PACA_COMPILE is on")
    request_timeout_s: float = Field(300.0, gt=0, description="one request, its queueing included: past it a "
                                     "504 naming the service, and its denoising stops (less if the caller's "
                                     "x-paca-timeout-s says so)")
    max_side: int = Field(1024, ge=64, description="largest working size a request may ask for")
    work_size: int | None = Field(None, gt=0, description="side the model runs at; default its native size")
    fit: Fit = Field("crop", description="how a frame becomes the working square")
    warmup: bool = Field(True, description="before /readyz says ready, run a 2-step pass through every pipeline "
                         "and each batch size of the step scheduler (compiled ones too, with PACA_COMPILE)")

    def model_spec(self) -> ModelSpec:
        return ModelSpec(model=self.model, controlnet=self.controlnet_model, depth=self.depth_model,
                         device=self.device, dtype=self.dtype, seed=self.weights_seed)


def env_names(cls: type[BaseSettings]) -> dict[str, str]:
    """Environment variable (upper case) -> field, as pydantic-settings reads them: the prefixed field name, or
    the field's own validation aliases (PACA_GENERATOR_PORT, then PACA_PORT)."""
    config = cls.model_config
    prefix = config.get("env_prefix", "")
    names: dict[str, str] = {}
    for field, info in cls.model_fields.items():
        alias = info.validation_alias
        choices = alias.choices if isinstance(alias, AliasChoices) else [] if alias is None else [alias]
        aliases = [c.path[0] if isinstance(c, AliasPath) else c for c in choices]
        for env in [a for a in aliases if isinstance(a, str)] or [prefix + field]:
            names[env.upper()] = field
    return names


def shared_variables(classes: Mapping[str, type[BaseSettings]],
                     environ: Mapping[str, str]) -> dict[str, dict[str, object]]:
    """Variables set in `environ` that several of these services read with different defaults (PACA_PORT,
    PACA_REQUEST_TIMEOUT_S): one value would give them all the same port, or the same timeout where the
    chain needs the bridge's longest. Variable -> {service: its default}."""
    given = {k.upper() for k in environ}
    readers: dict[str, dict[str, object]] = {}
    for service, cls in classes.items():
        for env, field in env_names(cls).items():
            readers.setdefault(env, {})[service] = cls.model_fields[field].default
    return {env: defaults for env, defaults in readers.items()
            if env in given and len(defaults) > 1 and len(set(map(repr, defaults.values()))) > 1}


def other_names(classes: Mapping[str, type[BaseSettings]], variable: str) -> list[str]:
    """The service-specific variables of the field `variable` sets (PACA_PORT -> PACA_GENERATOR_PORT, ...)."""
    out = []
    for cls in classes.values():
        names = env_names(cls)
        if variable in names:
            out += [env for env, field in names.items() if field == names[variable] and env != variable]
    return list(dict.fromkeys(out))
