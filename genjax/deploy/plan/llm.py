"""Planning Module backends (thesis ch.3): the cached appendix plans (offline default) and any
OpenAI-compatible chat-completions endpoint queried with the thesis prompt at temperature 0.

The endpoint comes from the environment: `GENJAX_LLM_BASE_URL` (e.g.
`https://api.openai.com/v1`; `/chat/completions` is appended), `GENJAX_LLM_MODEL` and
`GENJAX_LLM_API_KEY` (optional for local servers). The key is sent only in the
`Authorization` header; it is kept out of reprs, errors and logs. Stdlib `urllib` only.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import urllib.error
import urllib.request

from genjax.deploy.plan.parser import ParsedPlan, parse_plan
from genjax.deploy.plan.plans import CACHED_PLANS, CONDITIONS

log = logging.getLogger("genjax.psl")

ENV_BASE_URL, ENV_MODEL, ENV_API_KEY = (
    "GENJAX_LLM_BASE_URL",
    "GENJAX_LLM_MODEL",
    "GENJAX_LLM_API_KEY",
)


def build_prompt(description: str, conditions: tuple[str, ...] = CONDITIONS) -> str:
    """The thesis appendix prompt ("Overall prompt structure") for a task description."""
    return (
        f"Stage termination conditions: ({', '.join(conditions)}).\n"
        f"Task description: {description} Give me a simple plan to solve the task using only "
        "the stage termination conditions. Make sure the plan follows the formatting specified "
        "below and make sure to take into account object geometry. Formatting of output: a "
        "list in which each element looks like: (<object/region>, <operator>). Don't output "
        "anything else."
    )


@dataclasses.dataclass(frozen=True)
class ChatEndpoint:
    """An OpenAI-compatible chat-completions endpoint (the key never appears in repr)."""

    base_url: str
    model: str
    api_key: str = dataclasses.field(default="", repr=False)
    timeout: float = 60.0

    @classmethod
    def from_env(cls, env: dict | None = None) -> ChatEndpoint:
        env = os.environ if env is None else env
        base, model = env.get(ENV_BASE_URL, ""), env.get(ENV_MODEL, "")
        if not base or not model:
            raise ValueError(f"LLM planning needs {ENV_BASE_URL} and {ENV_MODEL} set")
        return cls(base.rstrip("/"), model, env.get(ENV_API_KEY, ""))

    def complete(self, prompt: str) -> str:
        """The assistant message for one user prompt (temperature 0)."""
        body = json.dumps(
            {
                "model": self.model,
                "temperature": 0,
                "messages": [{"role": "user", "content": prompt}],
            }
        ).encode()
        headers = {"Content-Type": "application/json"}
        if self.api_key:
            headers["Authorization"] = f"Bearer {self.api_key}"
        req = urllib.request.Request(
            f"{self.base_url}/chat/completions", data=body, headers=headers, method="POST"
        )
        log.info("PSL plan query: %s model=%s", self.base_url, self.model)
        try:
            with urllib.request.urlopen(req, timeout=self.timeout) as resp:
                out = json.loads(resp.read().decode())
        except urllib.error.HTTPError as e:  # status only: the body may echo the request
            raise RuntimeError(f"LLM endpoint {self.base_url}: HTTP {e.code}") from None
        try:
            return out["choices"][0]["message"]["content"]
        except (KeyError, IndexError, TypeError):
            raise RuntimeError(f"LLM endpoint {self.base_url}: no choices in reply") from None


def plan_task(
    task: str | None = None,
    scene_objects=None,
    backend: str = "cached",
    description: str | None = None,
    endpoint: ChatEndpoint | None = None,
) -> ParsedPlan:
    """A parsed, pruned plan for `task` (a `CACHED_PLANS` name) or a free `description`.

    backend "cached": the thesis appendix plan of `task`; "llm": the thesis prompt of the
    task's description (or `description`) sent to `endpoint` (default: from the environment).
    """
    if backend == "cached":
        if task not in CACHED_PLANS:
            raise KeyError(f"task: no cached plan for {task!r} (known: {sorted(CACHED_PLANS)})")
        text = CACHED_PLANS[task].plan
    elif backend == "llm":
        if description is None:
            if task not in CACHED_PLANS:
                raise KeyError(f"task: {task!r} has no description; pass description=")
            description = CACHED_PLANS[task].description
        text = (endpoint or ChatEndpoint.from_env()).complete(build_prompt(description))
    else:
        raise ValueError(f"backend: {backend!r} is not 'cached' or 'llm'")
    parsed = parse_plan(text, scene_objects)
    for p in parsed.pruned:
        log.warning("PSL plan: pruned %s (%s)", p.step, p.reason)
    return parsed
