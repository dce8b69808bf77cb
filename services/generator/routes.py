from __future__ import annotations

from fastapi import APIRouter, FastAPI, Request
from starlette.concurrency import run_in_threadpool

from paca import codec
from paca.denoise import CaptureOptions
from paca.goal import GoalResult, goal_program
from paca.goal.generate import check_goal_args
from paca.limits import check_cost
from paca.words import split_objects
from proto.http import GenerateRequest, GenerateResponse
from services.common.convert import framing_out, representations_out
from services.common.disconnect import unless_disconnected
from services.common.engine import NotReady
from services.common.model_app import EngineDep, SettingsDep
from services.common.timeouts import caller_timeout

router = APIRouter(prefix="/v1", tags=["generator"])


def _response(result: GoalResult, req: GenerateRequest) -> GenerateResponse:
    return GenerateResponse(
        image=codec.encode_rgb(result.image),
        seed=result.seed,
        line_map=codec.encode_rgb(result.line_map.image) if result.line_map is not None else None,
        objects=representations_out(result.objects, req.return_maps),
        depth=codec.encode_relative_depth(result.depth) if result.depth is not None else None,
        framing=framing_out(result.framing),
        timings=result.timings,
        warnings=result.warnings,
    )


@router.post("/generate")
async def generate(req: GenerateRequest, request: Request, engine: EngineDep,
                   settings: SettingsDep) -> GenerateResponse:
    """The goal scene for a prompt (3dof) or a prompt and the real RGB's line map (6dof), drawn at the
    working size; the results are on the frame's pixels."""
    timeout_s = caller_timeout(request, settings.request_timeout_s)  # a bad header is refused before any work
    if engine.models is None:
        raise NotReady(engine.error or "models are still loading")
    image = await run_in_threadpool(codec.decode_rgb, req.image, "image") if req.image else None
    objects = req.objects or split_objects(req.prompt)
    args = dict(prompt=req.prompt, objects=objects, mode=req.mode, image=image, steps=req.steps,
                guidance_scale=req.guidance_scale, height=req.height, width=req.width, max_side=settings.max_side,
                work_size=req.work_size or settings.work_size, fit=req.fit or settings.fit)
    framing = check_goal_args(engine.models, **args)
    check_cost(req.steps, framing.work, 1, settings.max_cost, "steps x work_size^2")
    capture = CaptureOptions(tau_region=req.tau_region, tau_core=req.tau_core)
    result = await unless_disconnected(request, engine.run(
        lambda m: goal_program(m, seed=req.seed, depth=req.return_depth, capture=capture, **args),
        timeout_s, group=request.state.request_id))
    return await run_in_threadpool(_response, result, req)


def include(app: FastAPI) -> None:
    app.include_router(router)
