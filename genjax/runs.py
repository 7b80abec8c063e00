"""Records of a `genjax train` run directory that rebuilding its env needs elsewhere.

`GRASP_KEEP`: the pre-grasp candidates the run's env kept (`grasp_keep` of pick/place/
grasp_handle/open/close). The scripted grasp check is a simulation: on another backend it
keeps a few other candidates, and `num_grasps` then spreads over a shifted list. A resume,
`genjax export`, a DAgger teacher loaded from the run and the export's `env_config` use the
recorded set instead.
"""

from __future__ import annotations

import dataclasses
import json
import os

from genjax.atomic import write_json

GRASP_KEEP = "grasp_keep.json"

#: env fields added after some runs and exports were recorded, whose default has changed
#: since: a record without one ran with this value (pick's and grasp_handle's teacher inputs
#: were off before they existed)
PREDATED = {"obs_grasp_target": False, "obs_arm_joints": False}


def with_predated(env_record: dict, cfg) -> dict:
    """`env_record` (a recorded env config) with each `PREDATED` field of `cfg` (the skill's
    config dataclass, or its field names) that it lacks set to the value it ran with."""
    names = {f.name for f in dataclasses.fields(cfg)} if dataclasses.is_dataclass(cfg) else set(cfg)
    return {**{k: v for k, v in PREDATED.items() if k in names and k not in env_record}, **env_record}


def record_run_grasps(run_dir: str, env, resume: bool, backend: str) -> None:
    """Writes `env`'s kept candidates to `run_dir/GRASP_KEEP` (a fresh run; a resumed one
    keeps its record); nothing when `env` ran no check."""
    keep = getattr(env, "grasp_keep", None)
    path = os.path.join(run_dir, GRASP_KEEP)
    if keep is None or (resume and os.path.exists(path)):
        return
    write_json(path, {"grasp_keep": [int(i) for i in keep], "backend": backend})


def with_run_grasps(run_dir: str, env_cfg):
    """`env_cfg` with `grasp_keep` = the run's recorded set (`GRASP_KEEP`) when it has one
    and `env_cfg` names none."""
    path = os.path.join(run_dir, GRASP_KEEP)
    if not hasattr(env_cfg, "grasp_keep") or env_cfg.grasp_keep or not os.path.exists(path):
        return env_cfg
    with open(path) as f:
        return dataclasses.replace(env_cfg, grasp_keep=tuple(json.load(f)["grasp_keep"]))


def env_record_with_grasps(env_record: dict, env) -> dict:
    """A run's env config record plus `grasp_keep` = the candidates `env` kept (when its
    config has the field and it ran a check or was given a set)."""
    keep = getattr(env, "grasp_keep", None)
    if keep is None or "grasp_keep" not in env_record:
        return dict(env_record)
    return {**env_record, "grasp_keep": [int(i) for i in keep]}
