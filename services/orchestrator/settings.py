from __future__ import annotations

from pydantic import AliasChoices, Field

from services.common.settings import ServiceSettings


class OrchestratorSettings(ServiceSettings):
    """The plan of one rearrangement: calls generator, attention and matcher (`PACA_*` variables)."""

    port: int = Field(8000, validation_alias=AliasChoices("PACA_ORCHESTRATOR_PORT", "PACA_PORT"),
                      description="HTTP port of the orchestrator (POST /v1/rearrange)")
    generator_url: str = Field("http://127.0.0.1:8001", description="the generator service (POST /v1/generate)")
    attention_url: str = Field("http://127.0.0.1:8002", description="the attention service (POST /v1/invert)")
    matcher_url: str = Field("http://127.0.0.1:8003", description="the matcher service (POST /v1/match)")
    connect_timeout_s: float = Field(5.0, gt=0, description="connecting to a service; a call that cannot "
                                     "connect is retried PACA_RETRIES times, then a 503 naming the service")
    inference_timeout_s: float = Field(360.0, gt=0, description="one generator or attention request; longer "
                                       "than their PACA_REQUEST_TIMEOUT_S (300), so they answer their own 504")
    match_timeout_s: float = Field(90.0, gt=0, description="one matcher request; longer than its "
                                   "PACA_REQUEST_TIMEOUT_S (60)")
    plan_timeout_s: float = Field(1800.0, gt=0, description="one /v1/rearrange, every call of it (less if the "
                                  "caller's x-paca-timeout-s says so); shorter than the bridge's "
                                  "PACA_REQUEST_TIMEOUT_S (1900)")
    retries: int = Field(2, ge=0, description="retries of a request that never reached its service")
    default_work_size: int = Field(512, gt=0, description="the working side the cost budget assumes when a "
                                                          "request names none (SD 1.5's)")
