# GPU: PPO experts for several ManipGen skills at once on one GPU, one process each (full
# preset unless a spec says otherwise), each under a wall-clock budget; a second call on the
# same warm machine resumes the runs that have checkpoints (XLA cache warm).
# Usage (device tool): bash benchmarks/skills_gpu.sh SECONDS "NAME=SKILL [flags];NAME=SKILL ..."
#   e.g. bash benchmarks/skills_gpu.sh 540 "place_box=place;open_door_bar=open --env.handle_family bar"
# A spec `NAME=distill:SKILL --teachers DIR [flags]` runs multitask DAgger instead (`genjax
# distill`; a teacher trained earlier in this folder is /tmp/skills/ITS_NAME). `--teachers @A,B`
# names runs of this call: the spec starts once runs A and B have ended (their budget may be
# set shorter with `--ppo.max_seconds S`), on a folder of links to their exports (the best
# evaluation; the run itself without one) in $ROOT/NAME.teachers, with the call's time left.
# STAGGER (s, default 60) delays the other runs' start after the first, so that one process
# compiles the MuJoCo Warp kernels (cached on disk) before the others load them. Everything returns as
# $OUT/skills.tar (each run's config.json, metrics.jsonl, eval.json, log_tail.txt), refreshed every
# 20 s, and $OUT/exports.tar (each finished run's genjax.export folder; a DAgger student's
# export, ~220 MB at full size, is over $OUT's limits: fetch it in pieces in later calls).
# CKPT_OUT=1 also returns each run's newest checkpoint ($OUT/ckpt/NAME.tar); carried next
# session in `.ckpt/`, the run resumes from it (a run longer than one session's device time).
source benchmarks/gpu_setup.sh
source benchmarks/warp_setup.sh
export PYTHONUNBUFFERED=1 JAX_COMPILATION_CACHE_DIR=/tmp/genjax_xla
export JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=5
SECS=${1:-540}; SPECS=${2:?"runs: NAME=SKILL [flags];..."}
EVAL_S=${EVAL_S:-150}  # training stops this long before SECS for the final eval + export
ROOT=${SKILLS_ROOT:-/tmp/skills}; mkdir -p $ROOT
source benchmarks/ckpt_carry.sh
ckpt_carry_in $ROOT .ckpt  # runs carried from an earlier session resume here
bundle() {  # logs travel as their last 20 kB (a full one can pass $OUT's 16 MB per file)
  for d in $ROOT/*/; do [ -f $d/log.txt ] && tail -c 20000 $d/log.txt > $d/log_tail.txt; done
  (cd $ROOT && tar -cf $OUT/skills.tar.part $(ls -d */config.json */metrics.jsonl */eval.json \
    */log_tail.txt 2>/dev/null) 2>/dev/null) && mv $OUT/skills.tar.part $OUT/skills.tar
}
( while sleep 20; do bundle; done ) &
BUNDLER=$!
START=$(date +%s); n=0; PIDS=()
IFS=';' read -ra RUNS <<< "$SPECS"
launch() {  # NAME SKILL FLAGS: one run under the call's time left, marked done when it ends
  local name=$1 skill=$2 flags=$3 run=$ROOT/$1 resume="" left cmd
  [ -d $run/checkpoints ] && resume="--resume"
  left=$(( SECS - ($(date +%s) - START) ))
  if [ "${skill#distill:}" != "$skill" ]; then  # distill:SKILL: multitask DAgger (flags name --teachers)
    cmd="distill ${skill#distill:} --dagger.max_seconds $(( left - EVAL_S ))"
  else
    cmd="train $skill --ppo.max_seconds $(( left - EVAL_S )) --ppo.checkpoint_env_state false"
  fi
  echo "start $name: genjax $cmd$flags $resume ($left s left)"
  timeout $(( left - 10 )) python3 -m genjax.cli $cmd --preset full --out $run $resume $flags \
    2>&1 | tr '\r' '\n' | awk -f benchmarks/log_filter.awk >> $run/log.txt
}
for spec in "${RUNS[@]}"; do
  name=${spec%%=*}; rest=${spec#*=}; skill=${rest%% *}; flags=${rest#"$skill"}
  run=$ROOT/$name; mkdir -p $run; rm -f $run/.done
  [ $n = 1 ] && sleep ${STAGGER:-60}
  deps=$(sed -n 's/.*--teachers @\([^ ]*\).*/\1/p' <<< "$flags")
  if [ -n "$deps" ]; then  # teachers trained in this call: start when they have ended
    tdir=$ROOT/$name.teachers; flags=${flags/@$deps/$tdir}
    ( for d in ${deps//,/ }; do while [ ! -f $ROOT/$d/.done ]; do sleep 5; done; done
      rm -rf $tdir; mkdir -p $tdir
      for d in ${deps//,/ }; do  # its export (the best evaluation), else the run's checkpoint
        if [ -f $ROOT/$d/export/policy.json ]; then ln -s $ROOT/$d/export $tdir/$d
        else ln -s $ROOT/$d $tdir/$d; fi
      done
      launch $name $skill "$flags"; touch $run/.done ) &
  else
    ( launch $name $skill "$flags"; touch $run/.done ) &
  fi
  PIDS+=($!); n=$(( n + 1 ))
done
wait "${PIDS[@]}"
kill $BUNDLER 2>/dev/null
bundle
# PPO exports (policy.json, a few MB); DAgger students (~220 MB) stay in $ROOT/NAME/export
(cd $ROOT && tar -cf $OUT/exports.tar $(ls -d */export/policy.json 2>/dev/null | xargs -r -n1 dirname)) 2>/dev/null
echo "call wall $(( $(date +%s) - START )) s"
for spec in "${RUNS[@]}"; do
  name=${spec%%=*}
  echo "== $name"; tail -4 $ROOT/$name/log.txt
  [ -f $ROOT/$name/eval.json ] && cat $ROOT/$name/eval.json | head -c 400 && echo
done
[ "${WARP_CACHE_OUT:-0}" = 1 ] && warp_cache_out
if [ "${CKPT_OUT:-0}" = 1 ]; then
  ckpt_carry_out $ROOT $OUT/ckpt $(for spec in "${RUNS[@]}"; do echo "${spec%%=*}"; done)
fi
