from __future__ import annotations

from fastapi import APIRouter, FastAPI, Request
from starlette.concurrency import run_in_threadpool

from paca import codec
from paca.denoise import CaptureOptions
from paca.limits import check_cost
from paca.real import RealResult, real_program
from paca.real.inversion import check_invert_args
from paca.words import split_objects
from proto.http import InvertRequest, InvertResponse
from services.common.convert import finite_or_none, framing_out, representations_out
from services.common.disconnect import unless_disconnected
from services.common.engine import NotReady
from services.common.model_app import EngineDep, SettingsDep
from services.common.timeouts import caller_timeout

router = APIRouter(prefix="/v1", tags=["attention"])


def _response(result: RealResult, req: InvertRequest) -> InvertResponse:
    return InvertResponse(
        reconstruction=codec.encode_rgb(result.reconstruction),
        objects=representations_out(result.objects, req.return_maps),
        psnr=finite_or_none(result.psnr),
        line_map=codec.encode_rgb(result.line_map.image) if result.line_map is not None else None,
        framing=framing_out(result.framing),
        timings=result.timings,
        warnings=result.warnings,
    )


@router.post("/invert")
async def invert(req: InvertRequest, request: Request, engine: EngineDep, settings: SettingsDep) -> InvertResponse:
    """The real scene's representation: DDIM inversion, then reconstruction with capture, at the working
    size; the results are on the frame's pixels."""
    timeout_s = caller_timeout(request, settings.request_timeout_s)  # a bad header is refused before any work
    if engine.models is None:
        raise NotReady(engine.error or "models are still loading")
    image = await run_in_threadpool(codec.decode_rgb, req.image, "image")
    objects = req.objects or split_objects(req.prompt)
    args = dict(image=image, prompt=req.prompt, objects=objects, mode=req.mode, steps=req.steps,
                max_side=settings.max_side, work_size=req.work_size or settings.work_size,
                fit=req.fit or settings.fit)
    framing = check_invert_args(engine.models, **args)
    check_cost(req.steps, framing.work, 2, settings.max_cost, "2 x steps x work_size^2 (inversion and reconstruction)")
    capture = CaptureOptions(tau_region=req.tau_region, tau_core=req.tau_core)
    result = await unless_disconnected(request, engine.run(
        lambda m: real_program(m, capture=capture, **args), timeout_s,
        group=request.state.request_id))
    return await run_in_threadpool(_response, result, req)


def include(app: FastAPI) -> None:
    app.include_router(router)
