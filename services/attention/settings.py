from __future__ import annotations

from services.common.settings import ModelServiceSettings


class AttentionSettings(ModelServiceSettings):
    """Thread B: DDIM inversion and reconstruction with capture (`PACA_*` variables)."""

    port: int = 8002
