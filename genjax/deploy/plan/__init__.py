"""Plan-Seq-Learn (thesis ch.3) on CPU: LLM/cached plans and their parser (`plans`, `parser`,
`llm`), vision-based sequencing with motion planning (`perception`, `sequencing`), stage
termination conditions (`envs_mjx.core.stages`, shared with the MJX PSL tasks), the episode pipeline (`pipeline`) and its robosuite scene
behind the peer bridge (`robosuite_scene`). Submodules import
lazily: `from genjax.deploy.plan import parser` stays free of JAX and MuJoCo."""

__all__ = [
    "llm",
    "parser",
    "perception",
    "pipeline",
    "plans",
    "robosuite_scene",
    "sequencing",
]
