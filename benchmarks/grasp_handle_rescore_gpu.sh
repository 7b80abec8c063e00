# GPU: rescore exported grasp_handle experts on the same 256 starts as the CPU rescoring
# (`grasp_handle_expert.py --impl warp --worlds 256 --policy export:DIR`; starts are
# PRNGKey(1) on every backend), so a CPU/GPU success gap can be split into the backend's
# physics and its pre-grasp set: each export runs with the GPU's own grasp check and, when
# ROOT/NAME.keep (comma-separated kept candidate indices, e.g. the CPU's) exists, again with
# that set (`--set grasp_keep=`). Each JSON also lists the kept set it used (`grasp_keep`).
# Usage (device tool, after gpu_setup.sh + warp_setup.sh): bash benchmarks/grasp_handle_rescore_gpu.sh ROOT
# where ROOT/NAME is an export folder; results: $OUT/rescore.tar (NAME[.keep].json, logs).
ROOT=${1:?"a folder of grasp_handle exports"}
R=/tmp/rescore; mkdir -p $R
for d in "$ROOT"/*/; do
  n=$(basename "$d"); [ -f "$d/policy.json" ] || continue
  python3 benchmarks/grasp_handle_expert.py --impl warp --worlds 256 --policy "export:$d" \
    --json $R/$n.json > $R/$n.log 2>&1
  echo "$n: $(grep -o '"success_rate": [0-9.]*' $R/$n.json | head -1)"
  if [ -f "$ROOT/$n.keep" ]; then
    python3 benchmarks/grasp_handle_expert.py --impl warp --worlds 256 --policy "export:$d" \
      --set "grasp_keep=$(cat "$ROOT/$n.keep")" --json $R/$n.keep.json > $R/$n.keep.log 2>&1
    echo "$n with $n.keep: $(grep -o '"success_rate": [0-9.]*' $R/$n.keep.json | head -1)"
  fi
  (cd $R && tar -cf $OUT/rescore.tar.part *.json *.log) && mv $OUT/rescore.tar.part $OUT/rescore.tar
done
