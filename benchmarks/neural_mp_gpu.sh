# GPU machine: Neural MP end to end on one warm machine, one stage per device call:
#   bash benchmarks/neural_mp_gpu.sh datagen SECONDS [WORKERS]   expert data on the CPU cores
#       (`genjax datagen neural-mp`, spawned worker processes: Ray does not travel), niced so
#       that GPU jobs of the same call keep their host threads; resumable
#   bash benchmarks/neural_mp_gpu.sh train SECONDS               `genjax train-mp` on it
#       (thesis sizes, `--train.max_seconds`), then export; resumable
#   bash benchmarks/neural_mp_gpu.sh eval SECONDS PROBLEMS [LIMIT] [N]  `genjax mp-eval` of the
#       base policy and of policy + TTO (100 x 100 rollouts), N processes each (3), all at once,
#       on the held-out problem JSON (.xz ok); reports are rewritten after every problem and a
#       later eval call resumes them
#   bash benchmarks/neural_mp_gpu.sh stash 0                     only gather carried data (below)
# Carried data: shards made elsewhere with the same dataset key (`genjax datagen neural-mp
# --seed 0 --shard-size 4`, e.g. on a CPU between sessions) travel in the git-ignored
# `data/mp_carry*/` folders (manifest.json + shard_*.h5; `benchmarks/mp_carry_split.py`
# splits a dataset into carry-sized folders, one per consecutive call); every stage first gathers what arrived into /tmp/mpcarry, and datagen/train
# start /tmp/mpdata from it once every shard its manifest lists is there (datagen resumes it).
# Data in /tmp/mpdata, run in /tmp/mprun; logs, summaries and reports of every stage so far
# collect in /tmp/mpout and return as ONE file, $OUT/mp.tar, refreshed every 20 s (a call
# brings back at most 8 files). A call's end kills every process it started: a stage put in the
# background of another must end first (datagen SECONDS < the foreground's); train logs append.
source benchmarks/gpu_setup.sh
export PYTHONUNBUFFERED=1 JAX_COMPILATION_CACHE_DIR=/tmp/genjax_xla
STAGE=${1:?"stage: datagen|train|eval"}; SECS=${2:?"seconds"}
D=/tmp/mpdata; R=/tmp/mprun; M=/tmp/mpout
mkdir -p $M
bundle() { tar -cf $OUT/mp.tar.$$ -C $M . 2>/dev/null && mv $OUT/mp.tar.$$ $OUT/mp.tar; }
( while sleep 20; do bundle; done ) &
BUNDLER=$!
trap 'kill $BUNDLER 2>/dev/null; bundle' EXIT
summary() {  # the dataset's manifest, without its per-shard list
  python3 - "$D" > $M/mp_datagen.json <<'EOF'
import json, sys
m = json.load(open(sys.argv[1] + "/manifest.json"))
print(json.dumps({k: v for k, v in m.items() if k != "shards"} | {"num_shards": len(m["shards"])}))
EOF
}
mkdir -p /tmp/mpcarry; cp -n data/mp_carry*/* /tmp/mpcarry/ 2>/dev/null
if [ ! -f $D/manifest.json ] && [ -f /tmp/mpcarry/manifest.json ]; then
  if python3 - <<'EOF'
import json, os, sys
m = json.load(open("/tmp/mpcarry/manifest.json"))
missing = [s["file"] for s in m["shards"] if not os.path.exists("/tmp/mpcarry/" + s["file"])]
print(f"carried data: {m['num_trajectories']} trajectories in {len(m['shards'])} shards, "
      f"{len(missing)} shards still to carry")
sys.exit(1 if missing else 0)
EOF
  then mkdir -p $D && cp /tmp/mpcarry/* $D/; fi
fi
case $STAGE in
stash) ;;
datagen)
  W=${3:-12}
  t0=$(date +%s)
  ( while sleep 30; do [ -f $D/manifest.json ] && summary; done ) &
  SUM=$!
  timeout $SECS nice -n 10 python3 -m genjax.cli datagen neural-mp --num-trajectories 10000000 \
    --out $D --workers $W --backend processes --seed 0 --shard-size 4 --quiet > $M/mp_datagen.log 2>&1
  kill $SUM 2>/dev/null; summary
  echo "datagen $(( $(date +%s) - t0 )) s: $(cat $M/mp_datagen.json)"
  ;;
train)
  resume=""; [ -d $R/checkpoints ] && resume="--resume"
  timeout $(( SECS + 120 )) python3 -m genjax.cli train-mp --data $D --out $R $resume \
    --train.max_seconds $SECS --train.checkpoint_every 2000 --train.buffer_shards 100000 2>&1 \
    | grep -v -i "warn" | tr '\r' '\n' | tail -c 20000 >> $M/mp_train.log
  tail -5 $M/mp_train.log
  cp $R/config.json $R/metrics.jsonl $R/eval.json $M/ 2>/dev/null
  ;;
eval)
  # N processes per planner (`--shard K/N`, 3 by default), base and TTO at once on the one
  # GPU (their planning times are shared-GPU times); `--resume`: a later call continues
  P=${3:?"problem JSON"}; LIMIT=${4:+--limit $4}; N=${5:-3}
  case $P in *.xz) xz -dc $P > /tmp/problems.json; P=/tmp/problems.json ;; esac
  PIDS=()
  for kind in neural-mp-base neural-mp; do
    for k in $(seq 0 $(( N - 1 ))); do
      ( timeout $SECS python3 -m genjax.cli mp-eval --problems $P --planner $kind:$R/export \
        --budget 10 --out $M/mp_eval_${kind}_$k.json --shard $k/$N --resume $LIMIT 2>&1 \
        | grep -v -i warn | tail -2 ) &
      PIDS+=($!)
    done
  done
  wait "${PIDS[@]}"
  for kind in neural-mp-base neural-mp; do
    python3 benchmarks/mp_eval_report.py "$kind=$(ls $M/mp_eval_${kind}_*.json | paste -sd,)"
  done
  ;;
esac
