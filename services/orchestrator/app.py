"""Orchestrator service: POST /v1/rearrange, one plan per frame, stateless.

The first call generates the goal (generator) while the real frame is inverted (attention), then
matches them (matcher). The response carries the goal handle; a call that sends it back with a new
frame only inverts and matches, and says per object whether it is within tolerance of its goal.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Annotated

import httpx
import numpy as np
from fastapi import APIRouter, Depends, FastAPI, Request
from fastapi.responses import JSONResponse
from starlette.concurrency import run_in_threadpool

from paca import codec
from paca.deadline import scope as deadline_scope
from paca.errors import InputError
from paca.framing import check_frame_side
from paca.limits import check_cost
from paca.rearrange import GoalSearch, Tolerance, in_place, is_done, refused
from paca.words import split_objects
from proto.http import (
    GenerateRequest,
    GoalSide,
    InvertRequest,
    InvertResponse,
    MatchRequest,
    MatchResponse,
    ObjectPlanOut,
    RealSide,
    RearrangeRequest,
    RearrangeResponse,
    RepresentationIn,
    UnmatchedOut,
)
from proto.http import Goal as GoalHandle
from services.common.app import install
from services.common.convert import decode_track
from services.common.disconnect import unless_disconnected
from services.common.errors import field_errors
from services.common.metrics import Metrics
from services.common.timeouts import caller_timeout
from services.orchestrator.clients import (
    AttentionClient,
    DependencyError,
    DependencyRejected,
    DependencyTimeout,
    GeneratorClient,
    MatcherClient,
)
from services.orchestrator.settings import OrchestratorSettings

router = APIRouter(prefix="/v1", tags=["orchestrator"])

# Where a field of a service's request came from in the client's request.
_FIELD_FROM = {"image": "frame.color", "height": "frame.color.height", "width": "frame.color.width"}


class Clients:
    def __init__(self, settings: OrchestratorSettings, http: httpx.AsyncClient) -> None:
        common = dict(http=http, connect_timeout_s=settings.connect_timeout_s, retries=settings.retries,
                      api_key=settings.api_key)
        self.generator = GeneratorClient("generator", settings.generator_url, timeout_s=settings.inference_timeout_s,
                                         **common)
        self.attention = AttentionClient("attention", settings.attention_url, timeout_s=settings.inference_timeout_s,
                                         **common)
        self.matcher = MatcherClient("matcher", settings.matcher_url, timeout_s=settings.match_timeout_s, **common)

    def all(self):
        return (self.generator, self.attention, self.matcher)


def get_clients(request: Request) -> Clients:
    return request.app.state.clients


ClientsDep = Annotated[Clients, Depends(get_clients)]


def _validate_frame(req: RearrangeRequest, mode: str) -> tuple[int, int]:
    """Everything about the client's frame the services would otherwise reject later, checked first."""
    rgb = codec.decode_rgb(req.frame.color, "frame.color")
    h, w = rgb.shape[:2]
    if (req.frame.depth is not None or req.frame.intrinsics is not None) and (
            turn := codec.exif_orientation(codec.b64decode(req.frame.color, "frame.color"), "frame.color")) != 1:
        raise InputError("frame.color", f"carries EXIF orientation {turn}, which would turn the colour image but not "
                                        "its depth or intrinsics: send it as the sensor took it")
    check_frame_side(h, "frame.color.height")
    check_frame_side(w, "frame.color.width")
    kept = req.goal.framing if req.goal is not None else None
    if kept is not None and kept.frame != [w, h]:
        raise InputError("frame.color", f"is {w}x{h}, the kept goal's frame {kept.frame[0]}x{kept.frame[1]}: "
                                        "re-observe with the same camera settings")
    if req.frame.depth is not None:
        depth = codec.decode_depth_mm(req.frame.depth, "frame.depth")
        if depth.shape != (h, w):
            raise InputError("frame.depth", f"is {depth.shape[1]}x{depth.shape[0]}, the color image {w}x{h}")
        if not np.any(depth > 0):
            raise InputError("frame.depth", "is all zero: no depth reading at all")
    if mode == "6dof":
        if req.frame.depth is None:
            raise InputError("frame.depth", "is required for mode '6dof'")
        if req.frame.intrinsics is None:
            raise InputError("frame.intrinsics", "is required for mode '6dof'")
    if req.frame.depth is not None and req.frame.intrinsics is None:
        raise InputError("frame.intrinsics", "is required to use frame.depth")
    if req.track is not None and req.goal is None:
        raise InputError("track", "is for re-observing a kept goal: send it with `goal`")
    decode_track(req.track, req.moved, req.goal.objects if req.goal else None)
    return h, w


def _rejected(exc: DependencyRejected) -> JSONResponse:
    errors = []
    for e in exc.errors:
        loc = [str(p) for p in e.get("loc", [])[1:]]
        head = _FIELD_FROM.get(loc[0], loc[0]) if loc else ""
        field = ".".join([head, *loc[1:]]) if head else "body"
        errors += field_errors(field, f"{exc.service}: {e.get('msg')}")
    return JSONResponse({"detail": errors}, status_code=422)


def _goal_rejected(exc: DependencyRejected) -> DependencyRejected:
    """The matcher refused the goal the client sent back: name its fields as the client wrote them."""
    renamed = {"objects": "representations"}
    errors = [{**e, "loc": ["body", "goal", *[renamed.get(p, p) for p in e["loc"][2:3]], *e["loc"][3:]]}
              for e in exc.errors if e.get("loc", [])[1:2] == ["goal"]]
    return DependencyRejected(exc.service, errors)


def _reps(objects) -> dict[str, RepresentationIn]:
    return {w: RepresentationIn(region=r.region, core=r.core) for w, r in objects.items()}


@router.post("/rearrange")
async def rearrange(req: RearrangeRequest, request: Request, clients: ClientsDep) -> RearrangeResponse:
    """A plan for this frame: per object, pick and place poses; `done` once all are at their goal."""
    # A client that leaves cancels the calls below, and with them the model services' work.
    settings: OrchestratorSettings = request.app.state.settings
    # goal attempts, inversion and reconstruction, each `steps` steps at the working size
    passes = 2 + (req.goal_attempts if req.goal is None else 0)
    check_cost(req.steps, req.work_size or settings.default_work_size, passes, settings.max_cost,
               "(goal_attempts + 2) x steps x work_size^2" if req.goal is None else "2 x steps x work_size^2")
    # One budget for every call of the plan: the caller's, if it waits less than ours (the bridge sends its own).
    budget = caller_timeout(request, settings.plan_timeout_s)
    with deadline_scope(time.monotonic() + budget):
        return await unless_disconnected(request, _rearrange(req, request.state.request_id, clients))


async def _rearrange(req: RearrangeRequest, rid: str, clients: Clients) -> RearrangeResponse:
    plan = _Planning(req, rid, clients)
    h, w = await run_in_threadpool(_validate_frame, req, plan.mode)
    inv_req = InvertRequest(image=req.frame.color, prompt=plan.prompt, objects=plan.objects, mode=plan.mode,
                            steps=req.steps, **plan.work)
    if req.goal is None:
        goal, goals, inv, matched = await plan.first_look(inv_req, h, w)
    else:
        goal, goals = req.goal, 0
        inv = await plan.timed("invert", clients.attention.invert(inv_req, rid))
        matched = await plan.match_goal(goal, inv)
    plan.warnings += inv.warnings
    return plan.response(goal, goals, inv, *matched)


Matched = tuple[MatchResponse | None, list[UnmatchedOut], str | None]  # the plan, its unmatched, a refusal


class _Planning:
    """One plan's calls: the task it is for (a kept goal's prompt, objects and mode, else the request's),
    and the seconds per stage and warnings they gather."""

    def __init__(self, req: RearrangeRequest, rid: str, clients: Clients) -> None:
        self.t0 = time.perf_counter()
        self.req, self.rid, self.clients = req, rid, clients
        self.timings: dict[str, float] = {}
        self.warnings: list[str] = []
        goal = req.goal
        if goal is not None and (goal.mode != req.mode or goal.prompt != req.prompt):
            self.warnings.append("re-observation uses the kept goal's prompt and mode")
        self.prompt = goal.prompt if goal else req.prompt
        self.objects = goal.objects if goal else (req.objects or split_objects(req.prompt))
        self.mode = goal.mode if goal else req.mode
        self.work = dict(work_size=req.work_size, fit=req.fit)

    async def timed(self, name: str, coro):
        s = time.perf_counter()
        try:
            return await coro
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - s

    async def match_goal(self, g: GoalHandle, inv: InvertResponse) -> Matched:
        """The matcher's plan; or None, its refusal of the representations as unmatched objects, and why."""
        req = self.req
        match_req = MatchRequest(mode=self.mode, intrinsics=req.frame.intrinsics, objects=self.objects,
                                 real=RealSide(objects=_reps(inv.objects), depth=req.frame.depth),
                                 goal=GoalSide(objects=g.representations, depth=g.depth, depth_kind="relative"),
                                 track=req.track, moved=req.moved, tolerance=req.tolerance,
                                 region_scale=inv.framing.scale if inv.framing else 1.0)
        try:
            m = await self.timed("match", self.clients.matcher.match(match_req, self.rid))
        except DependencyRejected as exc:
            if req.goal is not None and any(e.get("loc", [])[1:2] == ["goal"] for e in exc.errors):
                raise _goal_rejected(exc) from None
            # The client's frame was checked above, so the matcher refused the representations themselves.
            unmatched = [UnmatchedOut(**u.to_dict()) for u in refused(self.objects, self.mode, exc.detail).unmatched]
            return None, unmatched, exc.detail
        return m, m.unmatched, None

    async def first_look(self, inv_req: InvertRequest, h: int,
                         w: int) -> tuple[GoalHandle, int, InvertResponse, Matched]:
        """A goal generated while the frame is inverted, then goals of the next seeds until one gives every
        object a place (or the attempts run out): the best goal, how many were drawn, the inversion, its plan."""
        req, rid, clients, mode = self.req, self.rid, self.clients, self.mode
        gen_req = GenerateRequest(prompt=self.prompt, objects=self.objects, seed=req.seed, mode=mode,
                                  steps=req.steps, image=req.frame.color if mode == "6dof" else None, height=h,
                                  width=w, return_depth=mode == "6dof", **self.work)
        # Generator and attention need only the request: run them at once, cancel both if one fails.
        try:
            async with asyncio.TaskGroup() as tg:
                gen_task = tg.create_task(self.timed("generate", clients.generator.generate(gen_req, rid)))
                inv_task = tg.create_task(self.timed("invert", clients.attention.invert(inv_req, rid)))
        except* DependencyError as group:
            raise group.exceptions[0] from None
        gen, inv = gen_task.result(), inv_task.result()
        # Another seed usually draws a goal that gives every object a place (see paca.rearrange.GoalSearch).
        search = GoalSearch(req.seed, req.goal_attempts, len(self.objects))
        while True:
            candidate = GoalHandle(prompt=self.prompt, objects=self.objects, mode=mode, seed=gen.seed,
                                   image=gen.image, representations=_reps(gen.objects), depth=gen.depth,
                                   line_map=gen.line_map, framing=gen.framing)
            plan = await self.match_goal(candidate, inv)
            entries = plan[0].objects if plan[0] else ()
            if search.offer(candidate.seed, (candidate, plan, gen.warnings), plan[1], entries):
                break
            gen = await self.timed("generate", clients.generator.generate(
                gen_req.model_copy(update={"seed": search.next_seed}), rid))
        goal, kept, gen_warnings = search.best
        self.warnings += search.warnings + gen_warnings
        return goal, search.generated, inv, kept

    def response(self, goal: GoalHandle, goals: int, inv: InvertResponse, m: MatchResponse | None,
                 unmatched: list[UnmatchedOut], refusal: str | None) -> RearrangeResponse:
        """The plan as the client gets it: each object within tolerance or not, `done`, the goal to send back."""
        req, timings = self.req, self.timings
        tol = Tolerance(**req.tolerance.model_dump())
        if m is None:
            timings["total"] = time.perf_counter() - self.t0
            return RearrangeResponse(objects=[], unmatched=unmatched, done=False, goal=goal, goals_generated=goals,
                                     track=req.track,
                                     real_representations=_reps(inv.objects), reconstruction=inv.reconstruction,
                                     psnr=inv.psnr, framing=inv.framing, timings=timings,
                                     warnings=[*self.warnings, f"matcher refused the representations: {refusal}"])
        plans = [ObjectPlanOut(**o.model_dump(), within_tolerance=in_place(o, tol)) for o in m.objects]
        timings["total"] = time.perf_counter() - self.t0
        done = is_done([p.within_tolerance for p in plans], [u.reason for u in m.unmatched])
        return RearrangeResponse(objects=plans, unmatched=m.unmatched, done=done, goal=goal, goals_generated=goals,
                                 real_representations=_reps(inv.objects), reconstruction=inv.reconstruction,
                                 psnr=inv.psnr, depth_alignment=m.depth_alignment, table_frame=m.table_frame,
                                 track=m.track, framing=inv.framing,
                                 timings=timings, warnings=self.warnings)


def create_app(settings: OrchestratorSettings | None = None,
               mounts: dict[str, httpx.AsyncBaseTransport] | None = None) -> FastAPI:
    """`mounts`: httpx transports by URL prefix, for services reached other than over TCP (Ray Serve's
    deployment handles, `deploy/ray`); the clients, timeouts and error mapping stay the same."""
    settings = settings or OrchestratorSettings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        async with httpx.AsyncClient(mounts=mounts) as http:
            app.state.clients = Clients(settings, http)
            yield

    app = FastAPI(title="PACA orchestrator", version="0.1.0", lifespan=lifespan)
    app.state.settings = settings
    metrics = Metrics("orchestrator")

    async def ready() -> tuple[bool, str]:
        checks = await asyncio.gather(*(c.ready() for c in app.state.clients.all()))
        return all(ok for ok, _ in checks), "; ".join(d for _, d in checks)

    install(app, metrics, ready, settings, refusals=(400, 401, 413, 503, 504))

    @app.exception_handler(DependencyRejected)
    async def on_rejected(request: Request, exc: DependencyRejected) -> JSONResponse:
        metrics.failures.labels("orchestrator", "invalid_input").inc()
        return _rejected(exc)

    @app.exception_handler(DependencyTimeout)
    async def on_timeout(request: Request, exc: DependencyTimeout) -> JSONResponse:
        metrics.failures.labels("orchestrator", f"{exc.service}_timeout").inc()
        return JSONResponse({"detail": f"{exc.service} timed out: {exc.detail}", "service": exc.service},
                            status_code=504)

    @app.exception_handler(DependencyError)
    async def on_unavailable(request: Request, exc: DependencyError) -> JSONResponse:
        metrics.failures.labels("orchestrator", f"{exc.service}_unavailable").inc()
        return JSONResponse({"detail": f"{exc.service} unavailable: {exc.detail}", "service": exc.service},
                            status_code=503)

    app.include_router(router)
    return app
