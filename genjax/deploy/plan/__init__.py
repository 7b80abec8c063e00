"""Plan-Seq-Learn (thesis ch.3) on CPU: LLM/cached plans and their parser (`plans`, `parser`,
`llm`), vision-based sequencing with motion planning (`perception`, `sequencing`), stage
termination conditions (`stages`) and the episode pipeline (`pipeline`). Submodules import
lazily: `from genjax.deploy.plan import parser` stays free of JAX and MuJoCo."""

__all__ = ["llm", "parser", "perception", "pipeline", "plans", "sequencing", "stages"]
