# GPU: PPO pick (full preset) towards time-to-90%-success, resumable across device calls.
# Usage (device tool): bash benchmarks/ppo_pick_gpu.sh SECONDS [NUM_ENVS] [UPDATES] [extra genjax-train flags]
# The run directory lives on the GPU machine (/tmp/genjax_run); a second call on the same warm
# machine resumes it (--resume) with the XLA cache warm. Progress is copied to $OUT as it goes.
# pick's full preset steps on MuJoCo Warp: install the carried warp payload first on the same
# warm machine (`WARP_S=1 JAX_S=1 PG_S=0 bash benchmarks/warp_gpu.sh 1024`, see there), or pass
# `--impl jax`.
source benchmarks/gpu_setup.sh
SECS=${1:-540}; NE=${2:-8192}; UPD=${3:-650}; shift 3 || true
RUN=/tmp/genjax_run
# A carried host-side cache (grasp checks computed on CPU, `.gcache/`, git-ignored) skips the
# GPU grasp check at startup; the key hashes the compiled model, so a stale one is not used.
[ -d .gcache ] && export GENJAX_CACHE=$PWD/.gcache
# Progress that outlives the machine: every 20 s the newest checkpoint (without env state:
# a few MB) + config.json + metrics.jsonl are tarred to $OUT/run.tar; carry that file back as .run/run.tar
# (git-ignored) and a fresh machine resumes from it (fresh worlds, same learner state).
if [ ! -d $RUN/checkpoints ] && [ -f .run/run.tar ]; then
  mkdir -p $RUN && tar -xf .run/run.tar -C $RUN && echo "seeded $RUN from .run/run.tar"
fi
RESUME=""; [ -d $RUN/checkpoints ] && RESUME="--resume"
snapshot() {
  local n; n=$(ls $RUN/checkpoints 2>/dev/null | grep -E '^[0-9]+$' | sort -n | tail -1)
  [ -n "$n" ] && tar -cf $OUT/run.tar.part -C $RUN config.json checkpoints/$n \
    $(cd $RUN && ls metrics.jsonl 2>/dev/null) 2>/dev/null \
    && mv $OUT/run.tar.part $OUT/run.tar
}
export JAX_COMPILATION_CACHE_DIR=/tmp/genjax_xla JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=5
export PYTHONUNBUFFERED=1
( while sleep 20; do cp $RUN/metrics.jsonl $RUN/config.json $OUT/ 2>/dev/null; snapshot; done ) &
START=$(date +%s)
# Training stops itself EVAL_S before the call limit so the final evaluation + checkpoint run.
EVAL_S=${EVAL_S:-240}
timeout $SECS python3 -m genjax.cli train pick --preset full --num-envs $NE --updates $UPD \
  --out $RUN $RESUME --ppo.max_seconds $(( SECS - EVAL_S )) --ppo.checkpoint_env_state false "$@" 2>&1 | grep -v -i "warn" | tr '\r' '\n' | grep -v "it/s\]$" | tail -40
echo "call wall $(( $(date +%s) - START )) s, resume='$RESUME'"
cp $RUN/metrics.jsonl $RUN/config.json $RUN/eval.json $RUN/curve.png $OUT/ 2>/dev/null
snapshot
[ -d $RUN/export ] && tar -cf $OUT/export.tar -C $RUN export  # the trained policy (genjax.export)
ls $RUN $RUN/checkpoints 2>/dev/null | head -20
