"""Name -> env factory registry: `make(name, **overrides)` and `registered()`."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from envs_mjx.core.config import ConfigError

_REGISTRY: dict[str, tuple[Callable[..., Any], Callable[[], Any]]] = {}
_BUILTIN_LOADED = False


def register(name: str, factory: Callable[..., Any], default_config: Callable[[], Any]) -> None:
    """Registers `factory(config) -> Env` with `default_config() -> config dataclass`."""
    _REGISTRY[name] = (factory, default_config)


def registered() -> list[str]:
    """Names accepted by `make`, sorted."""
    _load_builtin()
    return sorted(_REGISTRY)


def default_config(name: str) -> Any:
    """The default config dataclass of env `name`."""
    _load_builtin()
    if name not in _REGISTRY:
        raise ConfigError(f"env: unknown env {name!r} (registered: {sorted(_REGISTRY)})")
    return _REGISTRY[name][1]()


def make(name: str, config: Any = None, **overrides: Any):
    """Builds env `name` from its default config (or `config`) with field `overrides`."""
    from envs_mjx.core.config import apply_overrides

    cfg = default_config(name) if config is None else config
    cfg = apply_overrides(cfg, overrides)
    if getattr(cfg, "impl", "jax") == "warp":
        _require_warp()
    return _REGISTRY[name][0](cfg)


def _require_warp() -> None:
    """impl='warp' needs MuJoCo Warp importable: say so in one line naming the field."""
    import importlib

    try:
        importlib.import_module("mujoco_warp")
    except ImportError as e:
        raise ConfigError(
            f"impl: 'warp' needs the mujoco-warp and warp-lang packages ({e}); "
            "install them or use impl='jax' (--impl jax)"
        ) from None


def _load_builtin() -> None:
    global _BUILTIN_LOADED
    if _BUILTIN_LOADED:
        return
    _BUILTIN_LOADED = True
    import envs_mjx.skills  # noqa: F401  (registers the built-in skills)
