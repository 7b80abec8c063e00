"""Deployable PPO policies: `export_policy` writes a directory, `load_policy` reads it back.

An export directory holds
  * `policy.jaxexport` - the deterministic policy (normalise -> MLP -> clip to [-1, 1])
    serialised with `jax.export` for a symbolic batch size, lowered for CPU and, where the
    installed jaxlib can, CUDA;
  * `weights.safetensors` - the same weights and normaliser statistics as plain tensors;
  * `policy.json` - sizes, layer order, activation, normaliser statistics, versions,
    caller metadata, and the sha256 of the other two files.
Each file is written atomically (temp file + rename) and `policy.json` last, so an export
interrupted while it replaces an older one leaves whole files that `load_policy` finds do
not belong together (a clear error, never a policy mixed from two exports).
`load_policy` imports only jax, numpy, json and safetensors (never Flax or `genjax.rl`),
so the CPU deployment adapter and other processes can run a policy with no trainer code.
It deserialises the exported program and falls back to a pure-jax MLP rebuilt from the
safetensors weights when that fails (other jax version, unsupported platform).
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from genjax.atomic import read_verified, write_bytes, write_hashed

FORMAT_VERSION = 1
EXPORTED_FILE = "policy.jaxexport"
WEIGHTS_FILE = "weights.safetensors"
CONFIG_FILE = "policy.json"
_NORM_EPS = 1e-8  # must equal genjax.normalize.normalize's default eps
_ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "elu": jax.nn.elu,
    "relu": jax.nn.relu,
    "tanh": jnp.tanh,
    "silu": jax.nn.silu,
}


def _versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"jax": jax.__version__}
    for dist in ("jaxlib", "flax", "genjax-manip"):
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            pass
    return out


def export_policy(
    out_dir: str | os.PathLike,
    params: Any,
    normaliser: Any,
    network_config: Any,
    obs_size: int,
    action_size: int,
    metadata: dict | None = None,
    platforms: tuple[str, ...] = ("cpu", "cuda"),
) -> str:
    """Writes the deterministic policy to `out_dir` (created); returns its path.

    Args:
      params: the policy's Flax variables (`TrainResult.params[1]`).
      normaliser: observation `RunningStats` (`TrainResult.params[0]`).
      network_config: the `NetworkConfig` the policy was built with
        (`TrainResult.networks.config`).
      obs_size, action_size: float32 [B, obs_size] in, float32 [B, action_size] out.
      metadata: JSON-serialisable extras (env name, training config, update count...).
      platforms: lowering targets; those the local jaxlib cannot lower are dropped.
    """
    import dataclasses

    from safetensors.numpy import save

    from genjax.rl.ppo.networks import make_ppo_networks

    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    nets = make_ppo_networks(obs_size, action_size, network_config)
    policy = nets.make_inference_fn((normaliser, params), deterministic=True)
    dummy_key = jnp.zeros((2,), jnp.uint32)
    fn = jax.jit(lambda obs: policy(obs, dummy_key)[0])

    (batch,) = jax.export.symbolic_shape("batch")
    spec = jax.ShapeDtypeStruct((batch, obs_size), jnp.float32)
    exported, used = None, ()
    for plats in (tuple(platforms), ("cpu",)):
        try:
            exported, used = jax.export.export(fn, platforms=plats)(spec), plats
            break
        except Exception:  # noqa: BLE001 - e.g. no CUDA lowering in this jaxlib
            continue
    files: dict[str, bytes] = {}
    if exported is not None:
        try:
            blob = exported.serialize()  # needs the `flatbuffers` package
        except ImportError as e:
            warnings.warn(f"export: {e}; writing weights only", stacklevel=2)
            exported, used = None, ()
        else:
            files = {EXPORTED_FILE: bytes(blob)}

    p = params["params"]
    layers = sorted(p["mlp"], key=lambda name: int(name.rsplit("_", 1)[1]))
    tensors = {"policy.log_std": np.asarray(p["log_std"], np.float32)}
    for name in layers:
        tensors[f"policy.{name}.kernel"] = np.asarray(p["mlp"][name]["kernel"], np.float32)
        tensors[f"policy.{name}.bias"] = np.asarray(p["mlp"][name]["bias"], np.float32)
    mean = np.asarray(normaliser.mean, np.float32)
    var = np.asarray(normaliser.var, np.float32)
    tensors["obs_norm.mean"], tensors["obs_norm.var"] = mean, var
    files[WEIGHTS_FILE] = save(tensors)
    sha256 = write_hashed(out_dir, files)  # policy.json, with their hashes, goes last

    obs_clip = float(network_config.obs_clip)
    config = {
        "format_version": FORMAT_VERSION,
        "kind": "ppo_gaussian_mlp",
        "obs_size": int(obs_size),
        "action_size": int(action_size),
        "activation": network_config.activation,
        "layers": [f"policy.{name}" for name in layers],
        "network": dataclasses.asdict(network_config)
        | {"obs_clip": obs_clip if np.isfinite(obs_clip) else None},
        "obs_clip": obs_clip if np.isfinite(obs_clip) else None,
        "norm_eps": _NORM_EPS,
        "action_clip": 1.0,
        "normaliser": {
            "mean": mean.tolist(),
            "var": var.tolist(),
            "count": float(np.asarray(normaliser.count)),
        },
        "exported_file": EXPORTED_FILE if exported is not None else None,
        "platforms": list(used),
        "versions": _versions(),
        "metadata": metadata or {},
        "sha256": sha256,
    }
    write_bytes(os.path.join(out_dir, CONFIG_FILE), json.dumps(config, indent=2).encode())
    return out_dir


class LoadedPolicy:
    """`policy(obs float32 [B, obs_size]) -> action float32 [B, action_size]` in [-1, 1].

    `backend` is "exported" (the `jax.export` program) or "weights" (pure-jax MLP);
    `config` is the parsed `policy.json`; `fallback_reason` says why "weights" was used.
    """

    def __init__(
        self,
        fn: Callable[[jax.Array], jax.Array],
        backend: str,
        config: dict,
        fallback_reason: str | None = None,
    ):
        self._fn = fn
        self.backend = backend
        self.config = config
        self.fallback_reason = fallback_reason  # why the exported program was not used

    def __call__(self, obs: Any) -> jax.Array:
        return self._fn(jnp.asarray(obs, jnp.float32))


def _platform() -> str:
    plat = jax.devices()[0].platform
    return {"gpu": "cuda"}.get(plat, plat)


def _from_exported(blob: bytes, config: dict) -> Callable[[jax.Array], jax.Array]:
    exported = jax.export.deserialize(bytearray(blob))
    if _platform() not in exported.platforms:
        raise RuntimeError(f"exported for {exported.platforms}, running on {_platform()}")
    fn = jax.jit(exported.call)
    fn(jnp.zeros((1, config["obs_size"]), jnp.float32)).block_until_ready()  # fail early
    return fn


def _from_weights(blob: bytes, config: dict) -> Callable[[jax.Array], jax.Array]:
    from safetensors.numpy import load

    w = {k: jnp.asarray(v) for k, v in load(blob).items()}
    act = _ACTIVATIONS[config["activation"]]
    layers = [(w[f"{n}.kernel"], w[f"{n}.bias"]) for n in config["layers"]]
    mean, var = w["obs_norm.mean"], w["obs_norm.var"]
    clip, eps, a_clip = config["obs_clip"], config["norm_eps"], config["action_clip"]

    @jax.jit
    def fn(obs: jax.Array) -> jax.Array:
        x = (obs - mean) / jnp.sqrt(var + eps)
        if clip is not None:
            x = jnp.clip(x, -clip, clip)
        for i, (kernel, bias) in enumerate(layers):
            x = x @ kernel + bias
            if i < len(layers) - 1:
                x = act(x)
        return jnp.clip(x, -a_clip, a_clip)

    return fn


def load_policy(directory: str | os.PathLike, prefer: str = "exported") -> LoadedPolicy:
    """Loads an `export_policy` directory as a `LoadedPolicy`.

    `prefer="exported"` deserialises the `jax.export` program and falls back to the
    safetensors weights if that fails; `prefer="weights"` uses the weights directly.
    """
    directory = os.fspath(directory)
    with open(os.path.join(directory, CONFIG_FILE)) as f:
        config = json.load(f)
    if config.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"format_version: {config.get('format_version')!r} is not {FORMAT_VERSION}"
        )
    if prefer not in ("exported", "weights"):
        raise ValueError(f"prefer: must be 'exported' or 'weights', got {prefer!r}")
    reason = "prefer='weights'" if prefer == "weights" else "no exported program in the export"
    if prefer == "exported" and config.get("exported_file"):
        try:
            blob = read_verified(directory, config["exported_file"], config, CONFIG_FILE)
            fn = _from_exported(blob, config)
            return LoadedPolicy(fn, "exported", config)
        except Exception as e:  # noqa: BLE001 - any deserialisation/platform failure -> weights
            reason = f"{type(e).__name__}: {e}"
    fn = _from_weights(read_verified(directory, WEIGHTS_FILE, config, CONFIG_FILE), config)
    return LoadedPolicy(fn, "weights", config, fallback_reason=reason)
