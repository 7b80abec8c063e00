"""Neural MP procedural scenes and planning problems (host side: numpy, CPU MuJoCo).

`categories`: the six parametric asset categories plus the table, each a typed config whose
ranges are the thesis table "Data Generation Hyper-parameters". `scene`: the placement
algorithm, mesh objects in task regions, MuJoCo export. `problems`: the problem JSON
format, a CPU MuJoCo collision checker and the start/goal sampler.
"""

from envs_mjx.assets.scenes._boxes import OrientedBox, boxes_overlap, penetration
from envs_mjx.assets.scenes.categories import (
    BUILDERS,
    CATEGORIES,
    CONFIGS,
    Asset,
    CabinetConfig,
    CubbyConfig,
    DishwasherConfig,
    MicrowaveConfig,
    OpenBoxConfig,
    ShelfConfig,
    SupportConfig,
    TableConfig,
    make_asset,
    make_support,
)
from envs_mjx.assets.scenes.problems import (
    CollisionChecker,
    Problem,
    ProblemConfig,
    goal_regions,
    load_problems,
    problem_type,
    problem_types,
    sample_problems,
    validate_problem,
    write_problems,
)
from envs_mjx.assets.scenes.scene import (
    PlacedObject,
    Scene,
    SceneConfig,
    generate_scene,
    scale_object,
)

__all__ = [
    "BUILDERS",
    "CATEGORIES",
    "CONFIGS",
    "Asset",
    "CabinetConfig",
    "CollisionChecker",
    "CubbyConfig",
    "DishwasherConfig",
    "MicrowaveConfig",
    "OpenBoxConfig",
    "OrientedBox",
    "PlacedObject",
    "Problem",
    "ProblemConfig",
    "Scene",
    "SceneConfig",
    "ShelfConfig",
    "SupportConfig",
    "TableConfig",
    "boxes_overlap",
    "generate_scene",
    "goal_regions",
    "load_problems",
    "make_asset",
    "make_support",
    "penetration",
    "problem_type",
    "problem_types",
    "sample_problems",
    "scale_object",
    "validate_problem",
    "write_problems",
]
