"""Why an instance gets no move: the `reason` of each `Unmatched`, one word a client can branch on."""

from __future__ import annotations

NO_GOAL_INSTANCE = "no_goal_instance"
NO_REAL_INSTANCE = "no_real_instance"
EMPTY_REPRESENTATION = "empty_representation"
DEPTH_MISSING = "depth_missing"
DEPTH_UNALIGNED = "depth_unaligned"  # the goal's depth fits the real table under no affine map
WORD_NOT_IN_GOAL = "word_not_in_goal"
WORD_NOT_IN_REAL = "word_not_in_real"
OFF_TABLE = "off_table"  # the goal puts the object where the real view shows nothing to rest it on
SHARED_PICK = "shared_pick"  # its pick is another entry's object: that entry moves it
TOO_MANY_INSTANCES = "too_many_instances"  # components of a word past MatchConfig.max_instances_per_word
SPLIT_INSTANCE = "split_instance"  # a re-observation's new piece of a region next to its word's instance in place
PLACE_TAKEN = "place_taken"  # its place lies on another object where that one will stand (paca.matching.order)
NOT_SEEN = "not_seen"  # a task's object out of view: a word all of whose regions are others', or a tracked one gone
REASONS: tuple[str, ...] = (
    NO_GOAL_INSTANCE,
    NO_REAL_INSTANCE,
    EMPTY_REPRESENTATION,
    DEPTH_MISSING,
    DEPTH_UNALIGNED,
    WORD_NOT_IN_GOAL,
    WORD_NOT_IN_REAL,
    OFF_TABLE,
    SHARED_PICK,
    TOO_MANY_INSTANCES,
    SPLIT_INSTANCE,
    PLACE_TAKEN,
    NOT_SEEN,
)
