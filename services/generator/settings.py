from __future__ import annotations

from pydantic import AliasChoices, Field

from services.common.settings import ModelServiceSettings


class GeneratorSettings(ModelServiceSettings):
    """Thread A: Stable Diffusion, line ControlNet and Marigold (`PACA_*` variables)."""

    port: int = Field(8001, validation_alias=AliasChoices("PACA_GENERATOR_PORT", "PACA_PORT"),
                      description="HTTP port of the generator (POST /v1/generate)")
