# GPU: our pick env on MuJoCo Warp (impl="warp") and on MJX impl="jax", then MuJoCo
# Playground PandaPickCube on warp: same machine, same call (ratios on one card).
# Usage (device tool): bash benchmarks/warp_gpu.sh "1024,4096,8192"
#   env: WARP_S / JAX_S / PG_S caps (s) per run, 0 skips the jax / Playground baseline; JAX_NS
#   (the jax size, default the first), PG_NS (Playground sizes, default ENVS); WARP_CACHE_OUT=1
#   returns the warp kernel cache (`.wpcache/` next time).
# warp-lang + mujoco-warp travel as two carried parts, `.wp1/` then `.wp2/` on the same warm
# machine (`warp_setup.sh`; build them here with `bash benchmarks/warp_payload.sh`).
source benchmarks/gpu_setup.sh
source benchmarks/warp_setup.sh
[ "$WARP_READY" = bad ] && exit 3
[ "$WARP_READY" = 1 ] || exit 0  # the other part comes on the next call
NS_LIST=${1:-1024,4096,8192}
python3 -c "import warp, mujoco_warp; print('warp', warp.__version__)" 2>&1 | tail -1
# the grasp set does not change the step cost: skip the grasp check on both backends.
# Order: warp at the first size, the jax baseline at JAX_NS, then warp at the other sizes
# (so a call cut short still holds one same-call ratio).
warp_bench() {  # warp's contact buffer is sized to the batch: 48 per world
  timeout ${WARP_S:-120} python3 -m genjax.cli bench env pick --num-envs $1 --steps 100 \
    --env.impl warp --env.naconmax $(( 48 * $1 )) --env.grasp_check false \
    --json $OUT/genjax_pick_warp_$1.json 2>&1 | grep -v -i "^module\|warn\|increase" | tail -2
}
SIZES=(${NS_LIST//,/ })
warp_bench ${SIZES[0]}
if [ "${JAX_S:-200}" -gt 0 ]; then  # JAX_S=0 skips the impl="jax" baseline
  timeout ${JAX_S:-200} python3 -m genjax.cli bench env pick --num-envs ${JAX_NS:-${SIZES[0]}} --steps 100 \
    --env.grasp_check false --json $OUT/genjax_pick_jax.json 2>&1 | grep -v -i "^module\|warn" | tail -3
fi
for N in "${SIZES[@]:1}"; do warp_bench $N; done
if [ "${PG_S:-100}" -gt 0 ]; then  # PG_S=0 skips the Playground reference
  NS=${PG_NS:-$NS_LIST} timeout ${PG_S:-100} python3 benchmarks/playground_anchor.py warp 0 2>&1 \
    | grep -v -i "^module\|warn" | tail -4
fi
if [ "${WARP_CACHE_OUT:-0}" = 1 ]; then warp_cache_out; fi  # the kernel cache back, for `.wpcache/`
