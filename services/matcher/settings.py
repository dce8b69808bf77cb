from __future__ import annotations

from pydantic import AliasChoices, Field

from paca.limits import MAX_INSTANCES_PER_WORD
from services.common.settings import ServiceSettings


class MatcherSettings(ServiceSettings):
    """Step 4 on the CPU: instances, assignment, ICP, poses (`PACA_*` variables)."""

    port: int = Field(8003, validation_alias=AliasChoices("PACA_MATCHER_PORT", "PACA_PORT"),
                      description="HTTP port of the matcher (POST /v1/match)")
    max_concurrency: int = Field(2, ge=1, description="matches computed at once; more wait")
    request_timeout_s: float = Field(60.0, gt=0, description=(
        "one match, its wait for a slot included: past it a 504 naming the matcher, and the match stops at its "
        "next step (less if the caller's x-paca-timeout-s says so)"))
    max_instances_per_word: int = Field(MAX_INSTANCES_PER_WORD, ge=1, description=(
        "connected components of one word that are matched, the largest; the rest are reported "
        "too_many_instances (each costs a fit, and a tiny PNG can hold thousands)"))
