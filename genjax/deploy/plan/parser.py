"""Parser of the thesis plan format: `[("region 1", "condition 1"), ..., ("region N",
"condition N")]`, with any of the quote styles LLMs and LaTeX produce (", ', ``...'', curly
quotes) and stray text around the list. Steps naming an unknown condition, or an object that
is not in the scene, are pruned (the thesis deletes hallucinated plan components) and
reported."""

from __future__ import annotations

import dataclasses
import re

from genjax.deploy.plan.plans import CONDITIONS, PlanStep

_OPEN_Q = "\"'`\u2018\u201c"
_CLOSE_Q = "\"'\u2019\u201d"
_STEP = re.compile(
    rf"\(\s*[{_OPEN_Q}]+(?P<target>[^{_CLOSE_Q}]+?)[{_CLOSE_Q}]+\s*,"
    rf"\s*[{_OPEN_Q}]+(?P<cond>[^{_CLOSE_Q}]+?)[{_CLOSE_Q}]+\s*\)"
)


@dataclasses.dataclass(frozen=True)
class Pruned:
    """A parsed step that was deleted, and why ("unknown condition" / "object not in scene")."""

    step: PlanStep
    reason: str


@dataclasses.dataclass(frozen=True)
class ParsedPlan:
    """Kept steps (in plan order) and the pruned ones."""

    steps: tuple[PlanStep, ...]
    pruned: tuple[Pruned, ...]


def _norm(s: str) -> str:
    return " ".join(s.strip().lower().split())


def parse_plan(
    text: str,
    scene_objects: tuple[str, ...] | list[str] | None = None,
    conditions: tuple[str, ...] = CONDITIONS,
) -> ParsedPlan:
    """Parses an LLM answer into plan steps.

    Targets and conditions are lower-cased and whitespace-normalised. A step whose condition
    is not in `conditions` is pruned; with `scene_objects` given, so is a step whose target is
    not one of them (compared normalised). Raises ValueError when the text holds no
    (target, condition) pair at all (nothing that looks like a plan).
    """
    matches = list(_STEP.finditer(text))
    if not matches:
        raise ValueError(f"no (object/region, condition) pairs in plan text: {text[:120]!r}")
    known = None if scene_objects is None else {_norm(o) for o in scene_objects}
    conds = {_norm(c) for c in conditions}
    kept, pruned = [], []
    for m in matches:
        step = PlanStep(_norm(m["target"]), _norm(m["cond"]))
        if step.condition not in conds:
            pruned.append(Pruned(step, "unknown condition"))
        elif known is not None and step.target not in known:
            pruned.append(Pruned(step, "object not in scene"))
        else:
            kept.append(step)
    return ParsedPlan(tuple(kept), tuple(pruned))


def format_plan(steps) -> str:
    """The thesis output format of `steps` (round-trips through `parse_plan`)."""
    return "[" + ", ".join(f'("{s.target}", "{s.condition}")' for s in steps) + "]"
