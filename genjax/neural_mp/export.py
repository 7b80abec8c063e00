"""Neural MP policy export (jax.export + safetensors + JSON) and loading from runs/exports.

An export directory holds `weights.safetensors` (every parameter, named by its '/'-joined
Flax path), `policy.json` (format version, `PolicyConfig`, robot point sampler, caller
metadata) and `policy_step.jaxexport`: one deterministic policy step, serialised with
`jax.export` for a symbolic batch size:
    (xyz [B, num_points, 3] cloud in robot/obstacle/goal order, q [B, 7], g [B, 7],
     prev_emb [B, E], first [B] bool) -> (logits [B, K], means [B, K, 7], stds [B, K, 7],
     emb [B, E])
with means/stds in delta_q / delta_scale units. `load_policy` rebuilds the Flax variables
from a run directory (`config.json` + `checkpoints/`), a checkpoint directory, or an
export directory.
"""

from __future__ import annotations

import json
import os

import jax
import jax.numpy as jnp
import numpy as np

from envs_mjx.core.config import from_dict, to_dict
from genjax.atomic import read_verified, write_bytes, write_hashed
from genjax.neural_mp.model import NeuralMP, PolicyConfig

FORMAT_VERSION = 1
WEIGHTS_FILE = "weights.safetensors"
CONFIG_FILE = "policy.json"
EXPORTED_FILE = "policy_step.jaxexport"


def _flat(params) -> dict[str, np.ndarray]:
    out = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]:
        out["/".join(str(getattr(k, "key", k)) for k in path)] = np.asarray(leaf, np.float32)
    return out


def _unflat(tensors: dict[str, np.ndarray]) -> dict:
    tree: dict = {}
    for name, v in tensors.items():
        node = tree
        *heads, last = name.split("/")
        for h in heads:
            node = node.setdefault(h, {})
        node[last] = jnp.asarray(v)
    return tree


def policy_step_fn(params, cfg: PolicyConfig):
    """The deterministic step `(xyz, q, g, prev_emb, first) -> (logits, means, stds, emb)`."""
    model = NeuralMP(cfg)

    def step(xyz, q, g, prev_emb, first):
        emb = model.apply(params, xyz, q, g, True, method=NeuralMP.encode)
        gmm = model.apply(params, prev_emb, emb, first, True, method=NeuralMP.decode_step)
        return gmm.logits, gmm.means, gmm.stds, emb

    return step


def export_policy(
    out_dir: str,
    params,
    cfg: PolicyConfig,
    robot_points: str,
    metadata: dict | None = None,
    platforms: tuple[str, ...] = ("cpu", "cuda"),
    with_step: bool = True,
) -> str:
    """Writes the export directory (files replaced atomically); returns its path.
    `with_step=False`: weights and policy.json only (no `jax.export` of the step; fast)."""
    from safetensors.numpy import save

    os.makedirs(out_dir, exist_ok=True)
    emb = cfg.pcd_head[-1] + 2 * cfg.joint_encoder[-1]
    (b,) = jax.export.symbolic_shape("batch")
    specs = (
        jax.ShapeDtypeStruct((b, cfg.num_points, 3), jnp.float32),
        jax.ShapeDtypeStruct((b, 7), jnp.float32),
        jax.ShapeDtypeStruct((b, 7), jnp.float32),
        jax.ShapeDtypeStruct((b, emb), jnp.float32),
        jax.ShapeDtypeStruct((b,), jnp.bool_),
    )
    fn = jax.jit(policy_step_fn(params, cfg))
    blob, used = None, []
    for plats in (tuple(platforms), ("cpu",)) if with_step else ():
        try:
            blob, used = jax.export.export(fn, platforms=plats)(*specs).serialize(), list(plats)
            break
        except Exception:  # noqa: BLE001 - e.g. no CUDA lowering in this jaxlib
            continue
    files = {EXPORTED_FILE: bytes(blob)} if blob is not None else {}
    files[WEIGHTS_FILE] = save(_flat(params))
    sha256 = write_hashed(out_dir, files)  # policy.json, with their hashes, goes last
    meta = {
        "format_version": FORMAT_VERSION,
        "kind": "neural_mp",
        "model": to_dict(cfg),
        "robot_points": robot_points,
        "embedding_size": emb,
        "exported_file": EXPORTED_FILE if blob is not None else None,
        "platforms": used,
        "jax": jax.__version__,
        "metadata": metadata or {},
        "sha256": sha256,
    }
    write_bytes(os.path.join(out_dir, CONFIG_FILE), json.dumps(meta, indent=2).encode())
    return out_dir


def load_policy(path: str) -> tuple[dict, PolicyConfig, str]:
    """(variables, PolicyConfig, robot point sampler) from an export directory, a
    `genjax train-mp` run directory, or its `checkpoints/` directory."""
    path = os.path.abspath(path)
    if os.path.exists(os.path.join(path, CONFIG_FILE)):
        from safetensors.numpy import load

        with open(os.path.join(path, CONFIG_FILE)) as f:
            meta = json.load(f)
        if meta.get("format_version") != FORMAT_VERSION or meta.get("kind") != "neural_mp":
            raise ValueError(
                f"{path}: not a Neural MP export (format {meta.get('format_version')!r})"
            )
        cfg = from_dict(PolicyConfig, meta["model"])
        weights = load(read_verified(path, WEIGHTS_FILE, meta, CONFIG_FILE))
        return _unflat(weights), cfg, meta["robot_points"]
    run = path if os.path.exists(os.path.join(path, "config.json")) else os.path.dirname(path)
    cfg_path = os.path.join(run, "config.json")
    if not os.path.exists(cfg_path):
        raise FileNotFoundError(
            f"{path}: no {CONFIG_FILE} (export) nor config.json (run directory)"
        )
    from genjax.neural_mp.train import TrainConfig, restore_params

    with open(cfg_path) as f:
        train_cfg = from_dict(TrainConfig, json.load(f)["train"])
    params = restore_params(os.path.join(run, "checkpoints"), train_cfg)
    return params, train_cfg.model, train_cfg.robot_points


__all__ = ["export_policy", "load_policy", "policy_step_fn"]
