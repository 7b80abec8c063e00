# GPU: our pick env on MuJoCo Warp (impl="warp") and on MJX impl="jax", then MuJoCo
# Playground PandaPickCube on warp: same machine, same call (ratios on one card).
# Usage (device tool): bash benchmarks/warp_gpu.sh "1024,4096,8192"
#
# The GPU machine has no warp-lang / mujoco-warp and cannot fetch them; their wheel (>=142 MB)
# is over one call's 64 MiB carry. So they travel as one xz tarball of the installed packages
# (warp without its tests and examples; mujoco_warp; absl), split in two:
# carry `.wp1` on one call and `.wp2` (+ payload.sha256) on the next, on the same warm
# machine. Each call copies its part to /tmp/wp; the call that finds both parts verifies,
# unpacks into /tmp/site and runs. Build the parts here with `bash benchmarks/warp_payload.sh`.
# A warp kernel cache from an earlier H100/H200 run (sm_90 cubins of MJX's mujoco_warp
# kernels, `.wpcache/warp_kcache.tar.xz.*`, 12 MB) skips the cold NVRTC compile (> 140 s);
# carry it with either part.
source benchmarks/gpu_setup.sh
mkdir -p /tmp/wp
cp .wp1/* .wp2/* /tmp/wp/ 2>/dev/null
cp .wpcache/* /tmp/wp/ 2>/dev/null
if [ ! -d /root/.cache/warp ] && ls /tmp/wp/warp_kcache.tar.xz.* >/dev/null 2>&1; then
  mkdir -p /root/.cache && cat /tmp/wp/warp_kcache.tar.xz.* | xz -dc | tar -xf - -C /root/.cache \
    && echo "warp kernel cache: unpacked $(ls /root/.cache/warp/* | wc -l) modules"
fi
if [ ! -f /tmp/site/.warp_ok ]; then
  if [ ! -f /tmp/wp/wp_part_00 ] || [ ! -f /tmp/wp/wp_part_01 ]; then
    echo "warp payload: have $(ls /tmp/wp | tr '\n' ' '); carry the other part next"; exit 0
  fi
  cat /tmp/wp/wp_part_00 /tmp/wp/wp_part_01 > /tmp/wp/payload.tar.xz
  (cd /tmp/wp && echo "$(cut -d' ' -f1 payload.sha256)  payload.tar.xz" | sha256sum -c --quiet) \
    || { echo "warp payload: checksum mismatch"; exit 3; }
  tar -xJf /tmp/wp/payload.tar.xz -C /tmp/site && touch /tmp/site/.warp_ok
fi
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
timeout ${JAX_S:-200} python3 -m genjax.cli bench env pick --num-envs ${JAX_NS:-${SIZES[0]}} --steps 100 \
  --env.grasp_check false --json $OUT/genjax_pick_jax.json 2>&1 | grep -v -i "^module\|warn" | tail -3
for N in "${SIZES[@]:1}"; do warp_bench $N; done
if [ "${PG_S:-100}" -gt 0 ]; then  # PG_S=0 skips the Playground reference
  NS=${PG_NS:-$NS_LIST} timeout ${PG_S:-100} python3 benchmarks/playground_anchor.py warp 0 2>&1 \
    | grep -v -i "^module\|warn" | tail -4
fi
