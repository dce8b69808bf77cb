"""Matcher service: POST /v1/match (steps 4 and 5 of the method). CPU only, stateless."""

from __future__ import annotations

import asyncio
import time
from typing import Annotated

from fastapi import APIRouter, Depends, FastAPI, Request
from starlette.concurrency import run_in_threadpool

from paca.deadline import scope as deadline_scope
from paca.matching import MatchConfig, match
from paca.matching import Tolerance as LibTolerance
from proto.http import MatchRequest, MatchResponse
from services.common.app import install
from services.common.convert import decode_match, decode_track, match_response
from services.common.engine import DeadlineExceeded
from services.common.metrics import Metrics
from services.common.timeouts import caller_timeout
from services.matcher.settings import MatcherSettings

router = APIRouter(prefix="/v1", tags=["matcher"])


def get_settings(request: Request) -> MatcherSettings:
    return request.app.state.settings


def get_slots(request: Request) -> asyncio.Semaphore:
    return request.app.state.slots


def get_config(request: Request) -> MatchConfig:
    return request.app.state.match_config


SettingsDep = Annotated[MatcherSettings, Depends(get_settings)]
SlotsDep = Annotated[asyncio.Semaphore, Depends(get_slots)]
ConfigDep = Annotated[MatchConfig, Depends(get_config)]


def _match(req: MatchRequest, config: MatchConfig, deadline: float) -> MatchResponse:
    """`deadline` (`time.monotonic()`): the match stops between two of its steps once past it."""
    t0 = time.perf_counter()
    track, moved = decode_track(req.track, req.moved, req.objects)
    real, goal, real_depth, goal_depth = decode_match(req)
    t1 = time.perf_counter()
    k = req.intrinsics
    with deadline_scope(deadline):
        result = match(goal, real, mode=req.mode, real_depth=real_depth, goal_depth=goal_depth,
                       intrinsics=(k.fx, k.fy, k.cx, k.cy) if k else None, goal_depth_kind=req.goal.depth_kind,
                       config=config, track=track, moved=moved, tolerance=LibTolerance(**req.tolerance.model_dump()),
                       region_scale=req.region_scale)
    return match_response(result, {"decode": t1 - t0, "match": time.perf_counter() - t1})


def _settle(work: asyncio.Future, slots: asyncio.Semaphore) -> None:
    """Free the slot; a match stopped past its deadline, its caller already answered 504, is no loose error."""
    slots.release()
    if not work.cancelled():
        work.exception()


@router.post("/match")
async def match_route(req: MatchRequest, request: Request, settings: SettingsDep, slots: SlotsDep,
                      config: ConfigDep) -> MatchResponse:
    """Pair goal and real instances per word; pick and place poses for each pair."""
    timeout_s = caller_timeout(request, settings.request_timeout_s)
    deadline, stop_at = asyncio.get_running_loop().time() + timeout_s, time.monotonic() + timeout_s
    try:
        async with asyncio.timeout_at(deadline):
            await slots.acquire()
    except TimeoutError as exc:
        raise DeadlineExceeded(f"waited past the {timeout_s:g} s deadline") from exc
    # The slot is freed when the computation ends, not when the caller stops waiting for it: a match
    # past its deadline holds a CPU until its next step, where it stops, so it counts until then.
    work = asyncio.ensure_future(run_in_threadpool(_match, req, config, stop_at))
    work.add_done_callback(lambda done: _settle(done, slots))
    try:
        async with asyncio.timeout_at(deadline):
            return await asyncio.shield(work)
    except TimeoutError as exc:  # the wait's, or the match's own stop (paca.deadline's is a TimeoutError)
        raise DeadlineExceeded(f"no result within the {timeout_s:g} s deadline") from exc


def create_app(settings: MatcherSettings | None = None) -> FastAPI:
    settings = settings or MatcherSettings()
    app = FastAPI(title="PACA matcher", version="0.1.0")
    app.state.settings = settings
    app.state.slots = asyncio.Semaphore(settings.max_concurrency)
    app.state.match_config = MatchConfig(max_instances_per_word=settings.max_instances_per_word)
    install(app, Metrics("matcher"), lambda: (True, "stateless; no model to load"), settings)
    app.include_router(router)
    return app
