# GPU: the DAgger buffer-size ablation (thesis app.: K = 1/10/100/1000 -> 78/82/85/75 % at 3.5K
# objects) on SKILL with the PPO teachers in TEACHERS, one process per K on one GPU
# (`skills_gpu.sh` runs them). Every iteration collects B_OBJ trajectories per object and then
# takes the same SGD_STEPS minibatch updates for every K (so only the data differ); the buffer
# holds the last K collections (B = B_OBJ x objects). Student success while collecting
# (`collect/student_success`: the student acts) is in each run's metrics.jsonl; the held-out
# student-vs-teacher evaluation runs at the end (its compile is inside the budget). A second call
# on the same warm machine resumes each run: the buffer is not checkpointed (K=100 holds ~10 GB),
# so the restored student first refills it with as many collections as it held (min(K,
# iterations); `--dagger.resume_refill`, no SGD step), then training goes on.
# Usage (device tool, after the warp setup calls of benchmarks/README.md):
#   bash benchmarks/dagger_k_ablation.sh SECONDS [K ...]      (default K: 1 10 100)
#   env: TEACHERS (runs/kab: place capsule + cylinder), SKILL (place), B_OBJ (32), SGD_STEPS (32)
#   e.g. TEACHERS=.teach/pick SKILL=pick (carry .teach: the pick box/cylinder/ellipsoid experts);
#   EXTRA: more skills_gpu.sh specs run beside the ablation ("NAME=distill:SKILL ...;...")
SECS=${1:-555}; shift
KS=${*:-1 10 100}
TEACHERS=${TEACHERS:-runs/kab}; SKILL=${SKILL:-place}; B_OBJ=${B_OBJ:-32}; SGD=${SGD_STEPS:-32}
n=$(ls -d $TEACHERS/*/ | wc -l)  # one teacher folder per object
C="--teachers $TEACHERS --dagger.envs_per_group $B_OBJ --dagger.trajectories_per_object $(( B_OBJ * n ))"
# epochs = SGD: at least SGD updates even when the buffer holds one batch (each epoch costs a
# permutation of the whole buffer, so no more)
C="$C --dagger.max_sgd_steps $SGD --dagger.epochs_per_iteration $SGD --dagger.eval_envs 64"
C="$C --dagger.eval_every 0 --dagger.iterations 100000 --dagger.checkpoint_every 10"
specs=""
for k in $KS; do specs="$specs${specs:+;}k$k=distill:$SKILL $C --dagger.buffer_k $k"; done
EVAL_S=${EVAL_S:-150} STAGGER=${STAGGER:-5} bash benchmarks/skills_gpu.sh $SECS "$specs${EXTRA:+;$EXTRA}"
