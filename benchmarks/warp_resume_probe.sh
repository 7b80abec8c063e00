# GPU: does a resumed MuJoCo Warp run crash at its first evaluation ("FFI callback error:
# Warp error: unknown stream", seen on 2026-12-19), and does the CUDA-graph mode or the
# persistent XLA cache matter? Each probe trains grasp_handle (door + bar, full preset) for
# SECS s, evaluates, exits, then resumes for SECS s more and evaluates again; the probes run
# side by side on one GPU. Spec: NAME:CACHE(on|off):GRAPH_MODE(auto|warp|warp_staged|none),
# warp's external-stream registration is reference counted by default
# (`envs_mjx.core.warp_streams`, the fix of the crash, 2026-12-22); GRAPH_MODE+norefcount runs
# a probe without the counts (GENJAX_WARP_STREAM_REFCOUNT=0), where a resumed grasp_handle run
# with `auto` evaluates without CUDA graphs (`genjax.cli.eval_base_env`): probe Warp's own
# graphs on resume with `warp`, e.g. "w_rc:on:warp;w:on:warp+norefcount".
# Usage (device tool): bash benchmarks/warp_resume_probe.sh 60 "auto_cache:on:auto;staged:on:warp_staged"
# Returns $OUT/probe.tar (each probe's log, metrics.jsonl, eval.json) and prints one line per launch.
# Run again on the same warm machine, a probe whose fresh leg left checkpoints only resumes
# (a call cut by its time limit mid-way); WARP_CACHE_OUT=1 returns warp's kernel cache.
source benchmarks/gpu_setup.sh
source benchmarks/warp_setup.sh
export PYTHONUNBUFFERED=1
SECS=${1:-60}; SPECS=${2:?"probes: NAME:CACHE:GRAPH_MODE;..."}
ROOT=${PROBE_ROOT:-/tmp/probe}; mkdir -p $ROOT
launch() {  # NAME CACHE MODE [--resume]
  local name=$1 cache=$2 mode=$3 t0=$(date +%s)
  if [ "$cache" = on ]; then
    export JAX_COMPILATION_CACHE_DIR=/tmp/genjax_xla_probe JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=5
  else
    unset JAX_COMPILATION_CACHE_DIR
  fi
  local refcount=1
  [ "${mode%+norefcount}" != "$mode" ] && refcount=0 && mode=${mode%+norefcount}
  GENJAX_WARP_STREAM_REFCOUNT=$refcount python3 -m genjax.cli train grasp_handle --impl warp --env.warp_graph_mode "$mode" --preset full \
    --out $ROOT/$name --ppo.max_seconds "$SECS" --ppo.checkpoint_env_state false $4 2>&1 \
    | tr '\r' '\n' | awk -f benchmarks/log_filter.awk >> $ROOT/$name.log
  local rc=${PIPESTATUS[0]}
  echo "probe $name cache=$cache mode=$mode refcount=$refcount ${4:-fresh}: rc=$rc $(( $(date +%s) - t0 )) s" | tee -a $ROOT/$name.log
}
IFS=';' read -ra PROBES <<< "$SPECS"
PIDS=()
for spec in "${PROBES[@]}"; do
  IFS=: read -r name cache mode <<< "$spec"
  # A probe whose fresh leg checkpointed in an earlier call on this machine only resumes.
  ( [ -d $ROOT/$name/checkpoints ] || launch "$name" "$cache" "$mode"
    launch "$name" "$cache" "$mode" --resume ) &
  PIDS+=($!)
done
bundle() {
  (cd $ROOT && tar -cf $OUT/probe.tar.part $(ls *.log */metrics.jsonl */eval.json 2>/dev/null)) 2>/dev/null \
    && mv $OUT/probe.tar.part $OUT/probe.tar
}
( while sleep 20; do bundle; done ) &
BUNDLER=$!
wait "${PIDS[@]}"
kill $BUNDLER 2>/dev/null
bundle
[ "${WARP_CACHE_OUT:-0}" = 1 ] && warp_cache_out
grep -h "^probe \|unknown stream\|final evaluation\|without CUDA graphs\|reference counted" $ROOT/*.log
