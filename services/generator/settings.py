from __future__ import annotations

from services.common.settings import ModelServiceSettings


class GeneratorSettings(ModelServiceSettings):
    """Thread A: Stable Diffusion, line ControlNet and Marigold (`PACA_*` variables)."""

    port: int = 8001
