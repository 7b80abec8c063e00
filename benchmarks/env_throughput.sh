# GPU: our pick env throughput, then Playground PandaPickCube's, same machine, same call.
# Usage (device tool): bash benchmarks/env_throughput.sh "1024,4096,8192"
source benchmarks/gpu_setup.sh
NS_LIST=${1:-1024,4096,8192}
timeout ${GENJAX_BENCH_TIMEOUT:-420} python3 -m genjax.cli bench env pick --num-envs $NS_LIST --steps 100 \
  --json $OUT/genjax_pick_jax.json 2>&1 | grep -v -i "warn\|warp" | tail -5
NS=$NS_LIST timeout ${PG_BENCH_TIMEOUT:-150} python3 benchmarks/playground_anchor.py jax 0 2>&1 | grep -v -i "warn\|warp" | tail -5
