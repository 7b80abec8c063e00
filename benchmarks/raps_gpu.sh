# GPU: RAPS-PPO (full preset, 2048 worlds) on the lift and door replicas in one device call,
# each task under a wall-clock budget (compile included); partial curves reach $OUT as they go.
# Usage (device tool): bash benchmarks/raps_gpu.sh [SECONDS_PER_TASK] [TASKS]
source benchmarks/gpu_setup.sh
export PYTHONUNBUFFERED=1 JAX_COMPILATION_CACHE_DIR=/tmp/genjax_xla
S=${1:-240}; TASKS=${2:-raps_lift,raps_door}
python3 benchmarks/raps_mjx.py --tasks $TASKS --seconds-per-task $S --updates 1000 \
  --json $OUT/raps_mjx_gpu.json --export $OUT/raps_export 2>&1 | grep -v -i warn | tail -40
