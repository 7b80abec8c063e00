"""PSL plans (thesis ch.3): an ordered list of (object/region, stage-termination condition)
steps, and the cached plans of the thesis appendix ("LLM Prompts and Plans") for every task
listed there. The cached plans are the offline default backend of the Planning Module; the
plan strings are kept verbatim in the thesis output format so they go through the same
parser as a live LLM answer."""

from __future__ import annotations

import dataclasses

#: Stage termination conditions the Planning Module may use (held constant across tasks).
CONDITIONS = ("grasp", "place", "push", "open", "close", "turn")


@dataclasses.dataclass(frozen=True)
class PlanStep:
    """One stage: the natural-language target region/object and its termination condition."""

    target: str
    condition: str


@dataclasses.dataclass(frozen=True)
class TaskPrompt:
    """A task of the thesis appendix: its description (the prompt's task text) and the plan
    GPT-4 returned, verbatim in the thesis output format."""

    suite: str
    description: str
    plan: str


#: Thesis appendix "LLM Prompts and Plans", task name -> description and plan (transcribed).
CACHED_PLANS: dict[str, TaskPrompt] = {
    # Robosuite
    "RS-PickPlaceCan": TaskPrompt(
        "robosuite", "can goes into bin 1.", '[("can", "grasp"), ("bin 1", "place")]'
    ),
    "RS-PickPlaceCereal": TaskPrompt(
        "robosuite", "cereal goes into bin 3.", '[("cereal", "grasp"), ("bin 3", "place")]'
    ),
    "RS-PickPlaceMilk": TaskPrompt(
        "robosuite", "milk goes into bin 2.", '[("milk", "grasp"), ("bin 2", "place")]'
    ),
    "RS-PickPlaceBread": TaskPrompt(
        "robosuite",
        "bread slice goes into bin 4.",
        '[("bread slice", "grasp"), ("bin 4", "place")]',
    ),
    "RS-PickPlaceCanBread": TaskPrompt(
        "robosuite",
        "can goes into bin 1, bread slice in bin 4.",
        '[("can", "grasp"), ("bin 1", "place"), ("bread slice", "grasp"), ("bin 4", "place")]',
    ),
    "RS-PickPlaceCerealMilk": TaskPrompt(
        "robosuite",
        "milk goes into in bin 2, cereal in bin 3.",
        '[("cereal", "grasp"), ("bin 3", "place"), ("milk", "grasp"), ("bin 2", "place")]',
    ),
    "RS-NutAssembly": TaskPrompt(
        "robosuite",
        "The silver nut goes on the silver peg and the gold nut goes on the gold peg.",
        '[("silver nut", "grasp"), ("silver peg", "place"), ("gold nut", "grasp"),'
        ' ("gold peg", "place")]',
    ),
    "RS-NutAssemblySquare": TaskPrompt(
        "robosuite",
        "The gold nut goes on the gold peg.",
        '[("gold nut", "grasp"), ("gold peg", "place")]',
    ),
    "RS-NutAssemblyRound": TaskPrompt(
        "robosuite",
        "The silver nut goes on the silver peg.",
        '[("silver nut", "grasp"), ("silver peg", "place")]',
    ),
    "RS-Lift": TaskPrompt("robosuite", "lift the red cube.", '[("red cube", "grasp")]'),
    "RS-Door": TaskPrompt("robosuite", "open the door.", '[("door handle", "grasp")]'),
    # Meta-World
    "MW-Assembly": TaskPrompt(
        "metaworld",
        "put the green wrench on the maroon peg.",
        '[("green wrench", "grasp"), ("maroon peg", "place")]',
    ),
    "MW-Disassemble": TaskPrompt(
        "metaworld", "remove the green wrench from the peg.", '[("green wrench", "grasp")]'
    ),
    "MW-Hammer": TaskPrompt(
        "metaworld",
        "use the red hammer to push in the nail.",
        '[("red hammer", "grasp"), ("nail", "push")]',
    ),
    "MW-Bin-Picking": TaskPrompt(
        "metaworld",
        "move the cube in the red bin into the blue bin.",
        '[("cube in red bin", "grasp"), ("blue bin", "place")]',
    ),
    # Kitchen
    "Kitchen-Microwave": TaskPrompt(
        "kitchen", "pull the microwave door open.", '[("microwave door handle", "open")]'
    ),
    "Kitchen-Slide": TaskPrompt(
        "kitchen",
        "use the rightmost vertical bar to slide the door.",
        '[("rightmost vertical bar", "open")]',
    ),
    "Kitchen-Light": TaskPrompt(
        "kitchen", "use the round knob to flick the light switch.", '[("knob", "turn")]'
    ),
    "Kitchen-Burner": TaskPrompt(
        "kitchen",
        "rotate the top left burner with the red tip.",
        '[("top left burner with the red tip", "turn")]',
    ),
    "Kitchen-Kettle": TaskPrompt("kitchen", "move the kettle forward.", '[("kettle", "push")]'),
    # Obstructed Suite
    "OS-Lift": TaskPrompt("obstructed", "lift red can from wooden bin.", '[("red can", "grasp")]'),
    "OS-Assembly": TaskPrompt(
        "obstructed",
        "move the table leg, which is already in your hand, into the empty hole.",
        '[("empty hole", "place")]',
    ),
    "OS-Push": TaskPrompt(
        "obstructed", "push the red block onto the green circle.", '[("red block", "grasp")]'
    ),
    # Ours: the CPU two-stage table-top task of `genjax.deploy.plan.pipeline` (not in the
    # thesis; the plan is what the thesis prompt format yields for a pick-place).
    "tabletop-pick-place": TaskPrompt(
        "genjax",
        "the red cube goes onto the green plate.",
        '[("red cube", "grasp"), ("green plate", "place")]',
    ),
}
