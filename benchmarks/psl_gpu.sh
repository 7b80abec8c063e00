# GPU: PSL-PPO (full preset, 4096 worlds, traced IK sequencing between stages) on
# psl_pick_place and psl_nut_peg in one device call, each task under a wall-clock budget
# (compile included, `--ppo.max_seconds`); writes success vs wall-clock to $OUT/psl_mjx_gpu.json.
# Usage (device tool): [FLAGS="--impl warp --num-envs 8192"] bash benchmarks/psl_gpu.sh [SECONDS_PER_TASK] [TASKS]
# (FLAGS: extra `genjax train` flags for every task; warp needs benchmarks/warp_setup.sh first)
source benchmarks/gpu_setup.sh
export PYTHONUNBUFFERED=1 JAX_COMPILATION_CACHE_DIR=/tmp/genjax_xla
S=${1:-240}; TASKS=${2:-psl_pick_place,psl_nut_peg}
# Training stops itself EVAL_S before the task budget so the final evaluation + export run.
EVAL_S=${EVAL_S:-60}
for T in ${TASKS//,/ }; do
  RUN=/tmp/psl_runs/$T
  rm -rf $RUN
  START=$(date +%s)
  timeout $(( S + 120 )) python3 -m genjax.cli train $T --preset full --out $RUN $FLAGS \
    --ppo.max_seconds $(( S - EVAL_S )) 2>&1 | grep -v -i warn | tr '\r' '\n' | grep -v "it/s\]$" | tail -8
  echo "$T: call wall $(( $(date +%s) - START )) s"
  mkdir -p $OUT/$T && cp $RUN/metrics.jsonl $RUN/config.json $RUN/eval.json $RUN/curve.png $OUT/$T/ 2>/dev/null
done
python3 - "$OUT" "$TASKS" <<'PY'
import json, os, sys
out, tasks = sys.argv[1], sys.argv[2].split(",")
res = {"benchmark": "psl_mjx_gpu", "preset": "full", "tasks": []}
gpu = os.path.join(out, "gpu.txt")
res["gpu"] = open(gpu).read().strip() if os.path.exists(gpu) else None
for t in tasks:
    d = os.path.join(out, t)
    recs = [json.loads(x) for x in open(os.path.join(d, "metrics.jsonl"))] if os.path.exists(
        os.path.join(d, "metrics.jsonl")) else []
    curve = [{"wall_s": r["wall_s"], "env_steps": r["env_steps"],
              "success_rate": r.get("episode/success_rate"),
              "stages_completed": r.get("episode/stage_complete"),
              "reward": r.get("episode/reward")} for r in recs]
    ev = os.path.join(d, "eval.json")
    res["tasks"].append({"task": t, "curve": curve,
                         "final_eval": json.load(open(ev)) if os.path.exists(ev) else None})
tmp = os.path.join(out, "psl_mjx_gpu.json.tmp")
json.dump(res, open(tmp, "w"), indent=1)
os.replace(tmp, os.path.join(out, "psl_mjx_gpu.json"))
for t in res["tasks"]:
    last = t["curve"][-1] if t["curve"] else {}
    print(t["task"], "last:", last, "eval:", t["final_eval"])
PY
