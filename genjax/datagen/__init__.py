"""Dataset generation: the Neural MP data engine (`neural_mp`) and its shard storage
(`shards`), driven by `genjax datagen neural-mp` (`cli`)."""

from genjax.datagen.neural_mp import (
    DatagenConfig,
    generate,
    run_unit,
    sample_unit_problems,
    unit_seed,
)
from genjax.datagen.shards import ShardWriter, iter_shards, read_dataset, read_manifest

__all__ = [
    "DatagenConfig",
    "ShardWriter",
    "generate",
    "iter_shards",
    "read_dataset",
    "read_manifest",
    "run_unit",
    "sample_unit_problems",
    "unit_seed",
]
