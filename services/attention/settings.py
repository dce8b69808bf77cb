from __future__ import annotations

from pydantic import AliasChoices, Field

from services.common.settings import ModelServiceSettings


class AttentionSettings(ModelServiceSettings):
    """Thread B: DDIM inversion and reconstruction with capture (`PACA_*` variables)."""

    port: int = Field(8002, validation_alias=AliasChoices("PACA_ATTENTION_PORT", "PACA_PORT"),
                      description="HTTP port of the attention service (POST /v1/invert)")
