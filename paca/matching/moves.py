"""After pairing: one move per object, and the words left with no object of their own.

Attention of one word can spill onto a neighbour of another word, so two entries may pick one
object: `one_move_per_object` keeps one of them (`shared_pick` for the rest). A word all of whose
regions are then other entries' objects has none of its own in view (`not_seen`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping

import numpy as np
from scipy.sparse.csgraph import connected_components

from paca.matching import reasons
from paca.matching.config import MatchConfig
from paca.matching.instances import Instance
from paca.matching.types import MatchResult, ObjectMatch, Unmatched


def words_not_seen(result: MatchResult, real: Mapping[str, list[Instance]]) -> None:
    """A word every region of which is another entry's object (shared_pick) has no object of its own in view:
    its object fell off the table, or is hidden; the table is not done while it is missing."""
    kept = {m.word for m in result.objects}
    for word, insts in real.items():
        if insts and word not in kept and not any(
                u.word == word and u.side == "real" and u.reason != reasons.SHARED_PICK for u in result.unmatched):
            result.unmatched.append(Unmatched(word, "real", None, reasons.NOT_SEEN, (
                f"each of its {len(insts)} regions lies on another entry's object: no {word} of its own is in view")))


def one_move_per_object(result: MatchResult, real: dict[tuple[str, int], Instance], cfg: MatchConfig) -> None:
    """Two entries whose picks are one object (each pick inside the other's region, or the picks closer than
    `shared_pick_m`) would send a gripper to the same place twice: one of them moves it, the other is reported
    `shared_pick`.

    Which one: the choice that moves the most objects, then leaves the most of the plan's words an object,
    then fits best. Attention of one word spilling onto its neighbour of another word (a fork's onto the
    spoon beside it, a pen's onto a stapler) claims the neighbour twice, and the spilling word has its own
    object elsewhere; taking the better fit alone gave the neighbour to the spilling word and left its own
    word with nothing to move.
    """
    entries = sorted(result.objects, key=lambda o: o.cost)
    n = len(entries)
    pairs = np.zeros((n, n), bool)
    for i in range(n):
        for j in range(i):  # _same_pick is symmetric
            pairs[i, j] = pairs[j, i] = _same_pick(entries[i], entries[j], real, cfg)
    clash = [{int(j) for j in np.flatnonzero(row)} for row in pairs]
    chosen: set[int] = set()
    groups: list[list[frozenset[int]]] = []  # per group of clashing entries, the ways to keep one per object
    labels = connected_components(pairs, directed=False)[1] if n else np.zeros(0, int)
    for label in np.unique(labels):
        group = [int(i) for i in np.flatnonzero(labels == label)]
        if len(group) == 1:
            chosen |= set(group)
        else:
            groups.append(_keeps(group, clash))
    ways = math.prod(len(g) for g in groups)
    combos = itertools.product(*groups) if ways <= _MAX_WAYS else [tuple(g[0] for g in groups)]
    fixed = {entries[i].word for i in chosen}

    def score(combo: tuple[frozenset[int], ...]) -> tuple[int, int, float]:
        kept = set().union(*combo)
        return (-len(kept), -len(fixed | {entries[i].word for i in kept}), sum(entries[i].cost for i in kept))

    chosen |= set().union(*min(combos, key=score, default=()))
    for i, m in enumerate(entries):
        if i not in chosen:
            other = next(entries[j] for j in sorted(clash[i]) if j in chosen)
            detail = f"its pick lies on {other.word}#{other.instance}, which is moved instead"
            result.unmatched.append(Unmatched(m.word, "real", m.instance, reasons.SHARED_PICK, detail))
    moved = {id(entries[i]) for i in chosen}
    result.objects = [m for m in result.objects if id(m) in moved]


_MAX_WAYS = 4096  # beyond this many combinations (a hostile plan), each group keeps its best fits greedily


def _keeps(group: list[int], clash: list[set[int]]) -> list[frozenset[int]]:
    """The maximal sets of a group's entries (in cost order) that keep no two clashing ones, best fits first.

    A group of n entries has at most 2^n subsets; groups past 10 entries keep only the greedy choice.
    """
    greedy: set[int] = set()
    for i in group:
        if not clash[i] & greedy:
            greedy.add(i)
    if len(group) > 10:
        return [frozenset(greedy)]
    out = [frozenset(greedy)]
    for bits in range(1, 1 << len(group)):
        pick = frozenset(group[k] for k in range(len(group)) if bits >> k & 1)
        free = all(not clash[i] & pick for i in pick)
        maximal = free and all(clash[j] & pick for j in group if j not in pick)
        if maximal and pick != out[0]:
            out.append(pick)
    return out


def _same_pick(a: ObjectMatch, b: ObjectMatch, real: dict[tuple[str, int], Instance], cfg: MatchConfig) -> bool:
    def inside(m: ObjectMatch, inst: Instance) -> bool:
        return inst.contains(*(round(c) for c in m.pick_pixel))

    if inside(a, real[b.word, b.instance]) and inside(b, real[a.word, a.instance]):
        return True
    gap = float(np.linalg.norm(np.subtract(a.pick.position, b.pick.position)))
    return a.units == b.units == "m" and gap < cfg.shared_pick_m


