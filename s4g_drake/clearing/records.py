"""The clearing's trial records: one AttemptRecord per detection, grasp attempt or push, the outcome
kinds a record can carry, and the counts a round is ended by. Reports read these, not the planner."""

from __future__ import annotations

from dataclasses import dataclass

NOT_LIFTED = "object not lifted"
UNLIFTED = (("empty_grasp", None), ("slipped", NOT_LIFTED))  # (outcome, cause or None for any): the grasp itself failed
FAILURE_KINDS = ("no_grasp", "unreachable", "empty_grasp", "slipped", "collision", "multiple_objects", "timeout", "simulation_error")
IDLE_KINDS = ("no_grasp", "unreachable")
GRASP, PUSH_KIND = "grasp", "push"  # AttemptRecord.kind
PUSHED, PUSH_FAILED = "pushed", "push_failed"  # a push record's outcomes
LOST_CAUSES = {
    "over": "released over the drop-off bin but landed outside it",
    "short": "still held where the carry stopped, outside the drop-off bin",
    "dropped": "dropped during the carry",
}


@dataclass(frozen=True)
class AttemptRecord:
    """One grasp attempt: its outcome ('success' or a failure kind) and what it cost.

    `scene_poses` are the objects' poses (N, 4, 4) when the attempt observed the scene and
    `scene_objects` their names (the planner's `object_names`), so the complete scene it met can be
    rebuilt from the record alone: a trial judges the executed grasp against it afterwards (`judged_*`,
    with the complete cloud drawn from `judge_seed`; `s4g_drake.clearing.trials.rejudge_attempt`), which tells a
    grasp the contact model rejects from one the simulated grip loses. `hand_error_*` are how far
    the grasp frame was from the planned grasp when the approach ended, before closing (position in mm,
    rotation in degrees, the nearer of the grasp and its symmetric twin; None if the approach never ended).
    `in_cone` says whether the executed grasp came from the selection's friction-cone tier (None without
    tiers or without an executed grasp). `target` is the object the grasp went for, an index into the
    planner's `object_bodies` (the object nearest the closing region when the approach ended, or the one
    lifted; -1 when the arm never reached a grasp), so a report can tell which objects fail. `allowance`
    (m) is the push allowance the executed grasp's selection needed (`Selection.allowance`; 0: clear of
    the observed cloud). `grasp_width` (m) is the planned grasp's width, whose pre-grasp opening the hand
    opened to (None without a planned grasp, and in reports written before hands opened per grasp).

    `kind` is "grasp" for a detection and the grasp it led to, "push" for a push (the module
    docstring): its `push_start` and `push_end` are where the closed hand's fingertips began and ended the
    push (world xyz), `push_contact` where they met the object ("side", or "top" for a drag; "" for a grasp
    and in reports written before drags), `target` the object nearest the pushed segment's centroid, and
    `planning_ms` the push's planning time.
    """

    index: int
    outcome: str
    cause: str
    sim_start: float
    sim_end: float
    processing_ms: float = 0.0
    inference_ms: float = 0.0
    selection_ms: float = 0.0
    planning_ms: float = 0.0
    unreachable: int = 0
    grasp_pose: tuple = ()
    grasp_score: float = 0.0
    repaired: bool = False
    scene_poses: tuple = ()
    scene_objects: tuple = ()
    judge_seed: int | None = None
    judged_antipodal: float | None = None
    judged_collision_free: bool | None = None
    hand_error_mm: float | None = None
    hand_error_deg: float | None = None
    in_cone: bool | None = None
    target: int = -1
    allowance: float = 0.0
    grasp_width: float | None = None
    kind: str = GRASP
    push_start: tuple = ()
    push_end: tuple = ()
    push_contact: str = ""

    @property
    def total_ms(self) -> float:
        return self.processing_ms + self.inference_ms + self.selection_ms + self.planning_ms

    @property
    def executed(self) -> bool:
        """Whether the attempt moved the arm to a grasp (not a detection without an executable grasp, nor a push)."""
        return self.kind == GRASP and self.outcome not in IDLE_KINDS


def executed_count(records: tuple[AttemptRecord, ...]) -> int:
    return sum(r.executed for r in records)


def trailing_idle(records: tuple[AttemptRecord, ...]) -> int:
    """How many of the last records in a row are detections without an executable grasp (since the last
    executed grasp or push)."""
    count = 0
    for record in reversed(records):
        if record.executed or record.kind == PUSH_KIND:
            break
        count += 1
    return count


def push_count(records: tuple[AttemptRecord, ...]) -> int:
    return sum(r.kind == PUSH_KIND for r in records)
