# GPU: the thesis' pose-noise ablation (PSL on RS-Can, table "Noisy Pose Ablation": success
# 1.0 / 1.0 / 1.0 / .75 / 0 at sigma 0 / 0.01 / 0.025 / 0.1 / 0.5) on `psl_pick_place`: one
# PSL-PPO run per sigma, trained online and evaluated (held out) under that noise on the
# Sequencing Module's pre-pose (`--env.pose_noise SIGMA`, the uniform `approach_noise` off), all
# at once on one GPU through skills_gpu.sh (its budget, resumes, skills.tar / exports.tar).
# Usage (device tool, after the warp setup calls of benchmarks/README.md):
#   bash benchmarks/psl_noise_gpu.sh SECONDS ["0 0.01 0.025 0.1 0.5"]
#   env: FLAGS (default "--impl warp --num-envs 8192"), TASK (psl_pick_place), EXTRA (more specs)
SECS=${1:-540}; SIGMAS=${2:-0 0.01 0.025 0.1 0.5}
FLAGS=${FLAGS:---impl warp --num-envs 8192}; TASK=${TASK:-psl_pick_place}
specs=""
for s in $SIGMAS; do
  specs="$specs${specs:+;}noise_${s//./p}=$TASK $FLAGS --env.approach_noise 0 --env.pose_noise $s"
done
EVAL_S=${EVAL_S:-90} STAGGER=${STAGGER:-30} bash benchmarks/skills_gpu.sh $SECS "$specs${EXTRA:+;$EXTRA}"
