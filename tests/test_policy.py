"""The scheduling policy on its own: which programs' rows go into a call, with no model and no tensor."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from paca.batching import OldestFirst, RoundRobin


@dataclass
class Job:
    rows: int
    group: tuple = ("64x64", False)


@dataclass
class Waiting:
    order: int
    job: Job


def waiting(*rows: int, group: tuple = ("64x64", False)) -> list[Waiting]:
    return [Waiting(order, Job(r, group)) for order, r in enumerate(rows)]


def turns(policy, programs: list[Waiting], max_batch: int, ticks: int) -> list[list[int]]:
    """The orders each of `ticks` calls takes, every program staying in flight (jobs that never end)."""
    return [[w.order for w in policy.choose(programs, max_batch)] for _ in range(ticks)]


@pytest.mark.parametrize("policy", [OldestFirst, RoundRobin])
def test_every_policy_keeps_what_the_runner_relies_on(policy) -> None:
    assert policy().choose([], 8) == []
    mixed = [*waiting(2, 2), Waiting(2, Job(2, ("32x32", False))), Waiting(3, Job(2, ("64x64", True)))]
    for chosen in (policy().choose(mixed, 8), policy().choose(mixed, 3)):
        assert chosen, "a tick always makes progress"
        assert len({w.job.group for w in chosen}) == 1, "one shape group per call"
        assert sum(w.job.rows for w in chosen) <= 8
    assert [w.order for w in policy().choose(waiting(12, 1), 8)] == [0], "a job over the budget runs alone"


def test_oldest_first_takes_the_oldest_then_others_of_its_group_that_fit() -> None:
    programs = [*waiting(2, 4, 2, 2), Waiting(4, Job(1, ("32x32", False)))]
    assert [w.order for w in OldestFirst().choose(programs, 6)] == [0, 1]
    assert [w.order for w in OldestFirst().choose(programs, 7)] == [0, 1]  # 2 + 4 + 2 > 7: the third waits
    assert [w.order for w in OldestFirst().choose(programs, 10)] == [0, 1, 2, 3]  # the other group never joins


def test_oldest_first_never_starves_the_oldest() -> None:
    """Whatever arrives, the oldest program runs in every call until it leaves."""
    programs = waiting(2, 2, 2)
    policy = OldestFirst()
    for tick in range(20):
        programs.append(Waiting(100 + tick, Job(1)))  # a stream of newcomers
        assert policy.choose(programs, 2)[0].order == 0
    assert turns(policy, waiting(2, 2, 2), 2, 3) == [[0], [0], [0]]  # the oldest runs to its end first


def test_round_robin_gives_each_program_a_turn() -> None:
    """Programs whose jobs never fit together share the calls in arrival order, one turn each."""
    programs = waiting(2, 2, 2)
    assert turns(RoundRobin(), programs, 2, 6) == [[0], [1], [2], [0], [1], [2]]
    assert turns(OldestFirst(), programs, 2, 3) == [[0], [0], [0]]


def test_round_robin_fills_each_call_from_the_leader_on() -> None:
    programs = waiting(1, 1, 1)
    assert turns(RoundRobin(), programs, 2, 3) == [[0, 1], [1, 2], [2, 0]]


def test_round_robin_serves_newcomers_and_survives_departures() -> None:
    policy = RoundRobin()
    programs = waiting(2, 2, 2)
    assert turns(policy, programs, 2, 2) == [[0], [1]]
    del programs[2]  # the next in turn left: the turn goes on after the last leader
    programs.append(Waiting(3, Job(2)))
    assert turns(policy, programs, 2, 3) == [[3], [0], [1]]
    assert turns(RoundRobin(), [Waiting(5, Job(2))], 2, 2) == [[5], [5]]


def test_a_scheduler_takes_the_policy_it_is_given(tiny) -> None:
    from paca.batching import StepScheduler

    policy = RoundRobin()
    scheduler = StepScheduler(tiny, max_batch=2, policy=policy)
    assert scheduler.policy is policy
    assert isinstance(StepScheduler(tiny).policy, OldestFirst)
