"""Atomic Orbax checkpoints of arbitrary training-state pytrees (no pickle anywhere).

A checkpoint of step `n` is the directory `<dir>/<n>/` holding two Orbax items: `state`
(every array leaf of the pytree, stored under positional names `leaf_00000`, ...) and
`meta` (JSON: the leaves' key paths plus caller metadata such as counters and config).
Orbax writes each checkpoint into a temporary directory and renames it when complete, so a
run killed mid-save leaves only finished checkpoints behind; the last `keep` are kept.
Restoring into a `target` pytree (same structure, e.g. a freshly initialised state) gives
back that structure with the target's shardings; without one, a flat `{key path: array}`.
"""

from __future__ import annotations

import os
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

_STATE = "state"
_META = "meta"


def _is_key(x: Any) -> bool:
    return isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _flatten(tree: Any) -> tuple[dict[str, Any], list[str], list[bool]]:
    """Array leaves by positional name. Zero-size leaves (e.g. `mjx.Data.mocap_pos` of a
    scene without mocap bodies) are left out: Orbax cannot store them, and their shape is
    all there is to restore (`_empty_leaves`)."""
    leaves_with_path, _ = jax.tree_util.tree_flatten_with_path(tree)
    arrays, paths, typed = {}, [], []
    for i, (path, leaf) in enumerate(leaves_with_path):
        is_key = _is_key(leaf)
        value = jax.random.key_data(leaf) if is_key else leaf
        if np.size(value) > 0:
            arrays[f"leaf_{i:05d}"] = value
        paths.append(jax.tree_util.keystr(path))
        typed.append(is_key)
    return arrays, paths, typed


def _empty_leaves(tree: Any) -> dict[str, list]:
    """{leaf name: [shape, dtype]} of the zero-size leaves `_flatten` leaves out."""
    out = {}
    for i, leaf in enumerate(jax.tree_util.tree_leaves(tree)):
        value = jax.random.key_data(leaf) if _is_key(leaf) else leaf
        if np.size(value) == 0:
            out[f"leaf_{i:05d}"] = [list(np.shape(value)), str(np.asarray(value).dtype)]
    return out


class Checkpointer:
    """Saves/restores pytrees under `directory`, keeping the newest `keep` steps."""

    def __init__(self, directory: str | os.PathLike, keep: int | None = 3):
        self.directory = os.path.abspath(os.fspath(directory))
        options = ocp.CheckpointManagerOptions(
            max_to_keep=keep, create=True, enable_async_checkpointing=False
        )
        self._manager = ocp.CheckpointManager(
            self.directory, options=options, item_names=(_STATE, _META)
        )

    def latest_step(self) -> int | None:
        """Newest complete step, or None when there is none."""
        return self._manager.latest_step()

    def all_steps(self) -> list[int]:
        return sorted(self._manager.all_steps())

    def save(self, step: int, tree: Any, metadata: dict | None = None) -> None:
        """Writes `tree` (any pytree of arrays) and JSON `metadata` as step `step`."""
        arrays, paths, typed = _flatten(tree)
        meta = {"leaf_paths": paths, "typed_keys": typed, "empty_leaves": _empty_leaves(tree),
                "user": metadata or {}}
        self._manager.save(
            int(step),
            args=ocp.args.Composite(
                **{_STATE: ocp.args.StandardSave(arrays), _META: ocp.args.JsonSave(meta)}
            ),
            force=True,
        )
        self._manager.wait_until_finished()

    def _meta(self, step: int) -> dict:
        return self._manager.restore(
            int(step), args=ocp.args.Composite(**{_META: ocp.args.JsonRestore()})
        )[_META]

    def metadata(self, step: int) -> dict:
        """The caller metadata saved with `step` (cheap: reads no arrays)."""
        return self._meta(step)["user"]

    def restore(self, step: int, target: Any = None) -> tuple[Any, dict]:
        """Returns (tree, metadata) of `step`; see the module docstring for `target`."""
        meta = self._meta(step)
        if target is None:
            state = self._manager.restore(
                int(step), args=ocp.args.Composite(**{_STATE: ocp.args.StandardRestore()})
            )[_STATE]
            empty = meta.get("empty_leaves", {})
            tree = {}
            for i, p in enumerate(meta["leaf_paths"]):
                name = f"leaf_{i:05d}"
                if name in empty:
                    tree[p] = np.zeros(empty[name][0], empty[name][1])
                else:
                    tree[p] = np.asarray(state[name])
            return tree, meta["user"]
        arrays, paths, typed = _flatten(target)
        if paths != meta["leaf_paths"]:
            missing = sorted(set(meta["leaf_paths"]) ^ set(paths))[:5]
            raise ValueError(
                f"checkpoint: step {step} in {self.directory} does not match the target "
                f"structure (differing leaves, first few: {missing})"
            )
        abstract = {k: _abstract(v) for k, v in arrays.items()}
        state = self._manager.restore(
            int(step), args=ocp.args.Composite(**{_STATE: ocp.args.StandardRestore(abstract)})
        )[_STATE]
        leaves = []
        target_leaves = jax.tree_util.tree_leaves(target)
        for i, is_key in enumerate(typed):
            name = f"leaf_{i:05d}"
            if name not in arrays:  # zero-size: nothing was stored, the target has the shape
                leaves.append(target_leaves[i])
                continue
            leaf = _like_target(state[name], target_leaves[i])
            leaves.append(jax.random.wrap_key_data(leaf) if is_key else leaf)
        treedef = jax.tree_util.tree_structure(target)
        return jax.tree_util.tree_unflatten(treedef, leaves), meta["user"]

    def close(self) -> None:
        self._manager.close()


def _like_target(leaf: Any, target: Any) -> Any:
    """Orbax hands back arrays committed to the target's device; a freshly initialised target
    is uncommitted. Committed arguments lower to another module (sharding annotations on the
    parameters), so a resumed run missed both jit's cache and the persistent XLA cache its
    fresh start had filled, and compiled its step anew (resumed DAgger on the H100: first
    iteration 216-339 s, a fresh start from the cache 111 s). An uncommitted target gets an
    uncommitted copy (through the host, once per restore)."""
    if isinstance(target, jax.Array) and not getattr(target, "_committed", True):
        return jax.numpy.asarray(np.asarray(leaf))
    return leaf


def _abstract(x: Any) -> Any:
    if isinstance(x, jax.Array):
        return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding)
    x = np.asarray(x)
    return jax.ShapeDtypeStruct(x.shape, x.dtype)


def save_checkpoint(
    directory: str | os.PathLike, step: int, tree: Any, metadata: dict | None = None, keep: int = 3
) -> None:
    """One-shot `Checkpointer(directory, keep).save(step, tree, metadata)`."""
    ckpt = Checkpointer(directory, keep)
    try:
        ckpt.save(step, tree, metadata)
    finally:
        ckpt.close()


def restore_latest(
    directory: str | os.PathLike, target: Any = None
) -> tuple[int, Any, dict] | None:
    """(step, tree, metadata) of the newest complete checkpoint in `directory`, or None."""
    if not os.path.isdir(directory):
        return None
    ckpt = Checkpointer(directory, keep=None)
    try:
        step = ckpt.latest_step()
        if step is None:
            return None
        tree, meta = ckpt.restore(step, target)
        return step, tree, meta
    finally:
        ckpt.close()
