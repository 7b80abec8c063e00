# GPU: the ready throughput benchmarks of the skills/DAgger/Neural MP rooms in one device call,
# each under its own time cap, results copied to $OUT as each finishes (a machine taken back
# mid-call keeps what is done).
# Usage (device tool): bash benchmarks/gpu_rooms.sh [MP_S] [DAGGER_S] [MULTI_S]   (a cap of 0 skips that step)
source benchmarks/gpu_setup.sh
export PYTHONUNBUFFERED=1 JAX_COMPILATION_CACHE_DIR=/tmp/genjax_xla
MP_S=${1:-170}; DG_S=${2:-230}; MO_S=${3:-150}; DG_ENVS=${DG_ENVS:-1024}
t0=$(date +%s)
[ "$MP_S" -gt 0 ] && timeout $MP_S python3 benchmarks/neural_mp_policy.py --json $OUT/neural_mp_policy_gpu.json 2>&1 \
  | grep -v -i warn | tail -8
echo "neural_mp_policy done at $(( $(date +%s) - t0 )) s"
# The same TTO with the Pallas FPS kernel, same call and card: the ratio is the result.
[ "$MP_S" -gt 0 ] && timeout $MP_S python3 benchmarks/neural_mp_policy.py --fps pallas --skip-train \
  --json $OUT/neural_mp_policy_pallas_gpu.json 2>&1 | grep -v -i warn | tail -4
echo "neural_mp_policy --fps pallas done at $(( $(date +%s) - t0 )) s"
[ "$DG_S" -gt 0 ] && timeout $DG_S python3 benchmarks/dagger_throughput.py --envs $DG_ENVS --json $OUT/dagger_throughput_gpu.json 2>&1 \
  | grep -v -i warn | tail -8
echo "dagger_throughput done at $(( $(date +%s) - t0 )) s"
[ "$MO_S" -gt 0 ] && timeout $MO_S python3 benchmarks/multi_object_memory.py --objects 100,500,1000 --worlds 4096 \
  --out $OUT/multi_object_memory_gpu.json 2>&1 | grep -v -i warn | tee $OUT/multi_object_memory_gpu.log | tail -8
echo "multi_object_memory done at $(( $(date +%s) - t0 )) s"
python3 -c "import jax, mujoco; print('versions jax', jax.__version__, 'mujoco', mujoco.__version__)"
