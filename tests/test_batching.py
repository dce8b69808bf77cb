"""The step scheduler: per-row DDIM equal to diffusers', results that do not depend on company,
continuous batching, fairness, deadlines and cancellation."""

import time

import numpy as np
import pytest
import torch
from diffusers import DDIMInverseScheduler, DDIMScheduler

from paca import deadline
from paca.batching import (
    Cancelled,
    DenoiseJob,
    StepScheduler,
    ddim_update,
    forward_schedule,
    inverse_schedule,
    run_programs,
)
from paca.denoise import to_uint8
from paca.goal import goal_program
from paca.matching import match
from paca.models.presets import sd_scheduler
from paca.real import real_program

PROMPT = "apple, orange, plate"


def sd_config(**changes) -> dict:
    """SD's scheduler config with `changes` (diffusers drops keys listed as defaults, so that list goes)."""
    config = {k: v for k, v in sd_scheduler().config.items() if k != "_use_default_values"}
    return config | changes
OBJECTS = ["apple", "orange", "plate"]


def scene(size: int = 64, shift: int = 0) -> np.ndarray:
    rgb = np.full((size, size, 3), 110, dtype=np.uint8)
    rgb[8:28, 8:40] = (220, 40, 40)
    rgb[36:58, 20:44] = (250, 160, 0)
    return np.roll(rgb, shift, axis=1)


# -- the per-row update against diffusers' own step ------------------------------------------------
@pytest.mark.parametrize("prediction_type", ["epsilon", "v_prediction", "sample"])
def test_rows_at_different_timesteps_step_as_diffusers_steps_each(prediction_type):
    config = sd_config(prediction_type=prediction_type)
    runs = [(forward_schedule(config, 10), DDIMScheduler.from_config(config), 10),
            (forward_schedule(config, 50), DDIMScheduler.from_config(config), 50),
            (inverse_schedule(config, 7), DDIMInverseScheduler.from_config(config), 7)]
    for _, ref, steps in runs:
        ref.set_timesteps(steps)
    g = torch.Generator().manual_seed(0)
    x = torch.randn(3, 4, 8, 8, generator=g)
    for i in range(50):
        live = [k for k, (s, _, _) in enumerate(runs) if i < len(s)]
        eps = torch.randn(len(live), 4, 8, 8, generator=g)
        a_from = torch.tensor([runs[k][0].alpha_from[i] for k in live])
        a_to = torch.tensor([runs[k][0].alpha_to[i] for k in live])
        ours = ddim_update(x[live], eps, a_from, a_to, prediction_type)
        for row, k in enumerate(live):
            schedule, ref, _ = runs[k]
            assert schedule.timesteps[i] == int(ref.timesteps[i])
            theirs = ref.step(eps[row:row + 1], ref.timesteps[i], x[k:k + 1]).prev_sample
            assert torch.equal(ours[row:row + 1], theirs), (k, i)
        x = x.clone()
        x[live] = ours


def test_clip_sample_is_honoured_and_thresholding_refused():
    config = sd_config(clip_sample=True, clip_sample_range=0.5)
    ref = DDIMScheduler.from_config(config)
    ref.set_timesteps(5)
    s = forward_schedule(config, 5)
    x, eps = torch.randn(1, 4, 4, 4) * 3, torch.randn(1, 4, 4, 4)
    ours = ddim_update(x, eps, torch.tensor([s.alpha_from[0]]), torch.tensor([s.alpha_to[0]]), clip_range=s.clip_range)
    assert torch.equal(ours, ref.step(eps, ref.timesteps[0], x).prev_sample)
    unclipped = ddim_update(x, eps, torch.tensor([s.alpha_from[0]]), torch.tensor([s.alpha_to[0]]))
    assert not torch.equal(ours, unclipped)
    with pytest.raises(ValueError, match="thresholding"):
        forward_schedule(sd_config(thresholding=True), 5)


def test_inverse_schedule_mirrors_the_forward_one():
    fwd, inv = forward_schedule(sd_scheduler().config, 10), inverse_schedule(sd_scheduler().config, 10)
    assert inv.timesteps == tuple(reversed(fwd.timesteps))
    assert inv.alpha_to[:-1] == inv.alpha_from[1:]  # each inverse step starts where the last one ended


# -- whole programs: alone equals batched ----------------------------------------------------------
def programs(tiny):
    """Three jobs' worth of different prompts, sizes, modes, seeds and step counts."""
    return [goal_program(tiny, PROMPT, OBJECTS, seed=1, steps=10, image=scene()),
            goal_program(tiny, "knife, fork", ["knife", "fork"], seed=2, steps=12, mode="6dof", image=scene(shift=5)),
            real_program(tiny, scene(), PROMPT, OBJECTS, steps=10),
            goal_program(tiny, "cup", ["cup"], seed=4, steps=6, image=scene(96), work_size=96)]


def image_of(result) -> np.ndarray:
    return result.image if hasattr(result, "image") else result.reconstruction


def assert_same(alone, together):
    assert np.abs(image_of(alone).astype(int) - image_of(together)).max() <= 1
    assert list(alone.objects) == list(together.objects)
    for word, rep in alone.objects.items():
        other = together.objects[word]
        assert np.abs(rep.mid - other.mid).max() < 1e-3 and np.abs(rep.final - other.final).max() < 1e-3
        assert np.array_equal(rep.region, other.region) and np.array_equal(rep.core, other.core)


def test_a_job_gives_the_same_result_alone_or_batched(tiny):
    alone = [run_programs(tiny, [p])[0] for p in programs(tiny)]
    scheduler = StepScheduler(tiny, max_batch=8)
    ticks = []
    scheduler.on_tick = ticks.append
    tasks = [scheduler.submit(p) for p in programs(tiny)]
    scheduler.run()
    for a, task in zip(alone, tasks, strict=True):
        assert task.error is None
        assert_same(a, task.result)
    # rows of three jobs (2 + 2 + 1) shared calls; the 96 px job has its own latent size, hence its own calls
    assert max(t.rows for t in ticks) == 5
    assert len(ticks) < sum(len(t) for t in [range(10), range(12), range(20), range(6)])


def test_the_same_plan_alone_or_batched(tiny):
    def plan(results):
        goal, real = results
        reps = [{w: {"region": r.region, "core": r.core} for w, r in x.objects.items()} for x in (goal, real)]
        return match(*reps, mode="3dof")

    args = dict(steps=10)
    alone = plan([run_programs(tiny, [goal_program(tiny, PROMPT, OBJECTS, seed=3, image=scene(), **args)])[0],
                  run_programs(tiny, [real_program(tiny, scene(), PROMPT, OBJECTS, **args)])[0]])
    together = plan(run_programs(tiny, [goal_program(tiny, PROMPT, OBJECTS, seed=3, image=scene(), **args),
                                        real_program(tiny, scene(), PROMPT, OBJECTS, **args)]))
    assert alone.objects, "the plan moves something"
    key = [(o.word, o.instance, o.goal_instance) for o in alone.objects]
    assert key == [(o.word, o.instance, o.goal_instance) for o in together.objects]
    for a, b in zip(alone.objects, together.objects, strict=True):
        assert np.allclose(a.pick.position, b.pick.position, atol=1e-6)
        assert np.allclose(a.place.position, b.place.position, atol=1e-6)
        assert np.allclose(a.transform, b.transform, atol=1e-6)
    assert [(u.word, u.reason) for u in alone.unmatched] == [(u.word, u.reason) for u in together.unmatched]


def test_jobs_join_and_leave_between_ticks(tiny):
    first, late = programs(tiny)[0], programs(tiny)[2]
    alone_late = run_programs(tiny, [programs(tiny)[2]])[0]
    scheduler = StepScheduler(tiny)
    a = scheduler.submit(first)
    for _ in range(4):
        scheduler.tick()
    b = scheduler.submit(late)  # joins at step 4 of the first
    rows = []
    scheduler.on_tick = lambda s: rows.append(s.rows)
    scheduler.run()
    assert a.error is None and b.error is None
    assert rows[:6] == [3] * 6  # the goal's 2 rows and the inversion's 1 for the goal's last 6 steps
    assert rows[6:] == [1] * (len(rows) - 6)  # then the inversion and reconstruction alone
    assert_same(alone_late, b.result)


def test_max_batch_caps_rows_and_one_is_the_serial_engine(tiny):
    scheduler = StepScheduler(tiny, max_batch=1)
    order = []
    scheduler.on_tick = lambda s: order.append(next(t.order for t in scheduler.tasks) if scheduler.tasks else None)
    seen = []

    def track(task):
        seen.append(task.order)

    tasks = [scheduler.submit(p, on_done=track) for p in programs(tiny)[:3]]
    ticks = []
    while scheduler.tasks:
        ticks.append(scheduler.tick())
    assert all(t.jobs == 1 for t in ticks)  # a CFG pair is one job: 2 rows even at max_batch 1
    assert seen == [t.order for t in tasks]  # oldest first, each to the end: the serial engine
    capped = StepScheduler(tiny, max_batch=3)
    stats = []
    capped.on_tick = stats.append
    for p in programs(tiny)[:3]:
        capped.submit(p)
    capped.run()
    assert max(s.rows for s in stats) == 3 and all(s.rows <= 3 for s in stats)


def test_the_oldest_job_always_runs(tiny):
    """Younger jobs fill what is left of a call; none waits behind a stream of newer ones."""
    scheduler = StepScheduler(tiny, max_batch=4)
    tasks = [scheduler.submit(goal_program(tiny, PROMPT, OBJECTS, seed=s, steps=4, image=scene())) for s in range(4)]
    first_steps = {}
    tick = 0
    while scheduler.tasks:
        oldest = scheduler.tasks[0]
        chosen = scheduler.choose()
        assert chosen[0] is oldest
        for t in chosen:
            first_steps.setdefault(t.order, tick)
        scheduler.tick()
        tick += 1
        if tick == 2:  # newcomers arrive while the first two run
            tasks.append(scheduler.submit(goal_program(tiny, "cup", ["cup"], seed=9, steps=4, image=scene())))
    assert all(t.error is None for t in tasks)
    assert first_steps[tasks[2].order] < first_steps[tasks[4].order]  # arrival order, not luck


def test_a_job_past_its_deadline_leaves_at_the_next_tick_and_frees_its_rows(tiny):
    """The deadline passes between ticks by moving it, not by racing the clock (fast machines finish first)."""
    scheduler = StepScheduler(tiny)
    slow = scheduler.submit(goal_program(tiny, PROMPT, OBJECTS, steps=50, image=scene()),
                            deadline=time.monotonic() + 3600)
    other = scheduler.submit(real_program(tiny, scene(), PROMPT, OBJECTS, steps=10))
    stats = []
    scheduler.on_tick = stats.append
    scheduler.tick()
    assert stats[-1].rows == 3  # the goal's two guidance rows beside the inversion's one
    slow.deadline = time.monotonic() - 0.5
    scheduler.run()
    assert isinstance(slow.error, deadline.DeadlineExceeded) and "generate job" in str(slow.error)
    assert "step 1 of 50" in str(slow.error)
    assert other.error is None and other.result.psnr > 0
    assert len(stats) > 2 and all(s.rows == 1 for s in stats[1:])  # once it left, its two rows are gone


def test_a_cancelled_job_stops(tiny):
    scheduler = StepScheduler(tiny)
    task = scheduler.submit(goal_program(tiny, PROMPT, OBJECTS, steps=50, image=scene()))
    for _ in range(3):
        scheduler.tick()
    task.cancel("the caller went away")
    assert scheduler.tick() is None
    assert isinstance(task.error, Cancelled) and "went away" in str(task.error)
    assert not scheduler.tasks


def test_in_process_deadline_scope_still_applies(tiny):
    from paca.goal import generate_goal

    with deadline.scope(time.monotonic() - 1), pytest.raises(deadline.DeadlineExceeded):
        generate_goal(tiny, PROMPT, OBJECTS, steps=5)


def test_a_failing_program_fails_alone(tiny):
    def broken():
        job = yield DenoiseJob(latents=torch.zeros(1, 4, 8, 8), schedule=forward_schedule(sd_scheduler().config, 3),
                               embeds=torch.zeros(1, 77, tiny.sd.unet.config.cross_attention_dim))
        raise ValueError(f"after {job.step} steps")

    scheduler = StepScheduler(tiny)
    bad = scheduler.submit(broken())
    good = scheduler.submit(real_program(tiny, scene(), PROMPT, OBJECTS, steps=4))
    scheduler.run()
    assert isinstance(bad.error, ValueError) and "after 3 steps" in str(bad.error)
    assert good.error is None


def test_capture_memory_per_job_does_not_grow_with_company(tiny):
    def peak(results):
        return [sum(2 * r.mid.nbytes for r in x.objects.values()) for x in results]

    alone = peak([run_programs(tiny, [p])[0] for p in programs(tiny)[:3]])
    assert peak(run_programs(tiny, programs(tiny)[:3])) == alone


def test_the_batched_image_is_diffusers_image(tiny):
    """A 6-DoF job alone is the ControlNet pipeline's own result (the 3-DoF case is in test_capture)."""
    from PIL import Image

    from paca.denoise import denoise_with_capture

    control = Image.fromarray(scene())
    ours, _ = denoise_with_capture(tiny, "6dof", PROMPT, OBJECTS, steps=5, guidance_scale=7.5, height=64, width=64,
                                   control=control, generator=torch.Generator().manual_seed(2))
    theirs = tiny.controlnet(PROMPT, image=control, num_inference_steps=5, guidance_scale=7.5, height=64, width=64,
                             generator=torch.Generator().manual_seed(2), output_type="np").images[0]
    assert np.array_equal(ours, to_uint8(theirs))
