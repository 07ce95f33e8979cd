#!/usr/bin/env bash
# The paper's grid at its budget, block by block, in two lanes of one run at a time (scripts/sweep.sh).
#
#   scripts/paper_budget.sh [--dry-run] [--no-check] [--code DIR] RUN_DIR [BLOCK ...]
#
# Blocks (default: all, in this order; seed-major inside each):
#   1  Procgen starpilot, gae and bae, seed 1, 1M steps (64 envs x 256 steps, --bf16): this checkout's code
#   2  HalfCheetah, the authors' released BAE configuration (bae-authors), seeds 1-5
#   3  HalfCheetah and Quadruped Run, gae and bae, seeds 6-10
#   4  Quadruped Run, bae-authors, seeds 1-5
#   5  Cartpole Three Poles, gae and bae seeds 6-10, bae-authors seeds 1-5
#   6  rad and drac: Cartpole Three Poles drac seed 4, rad and drac seed 5; HalfCheetah seeds 1-5
#   7  Minitaur, gae and bae, seeds 1-5
#   8  Quadruped Run, rad and drac, seeds 1-5
#   9  Cartpole Three Poles, the BAE variants below, seeds 1-5
#  10  HalfCheetah, the BAE variants below, seeds 1-5
#  11  Procgen starpilot, gae and bae, seeds 1-5, float32 (--no-bf16), in rounds: every run to 0.5M steps,
#      then every run continued to 1M, 1.5M and 2M; each round's final models kept as model_<steps>.pt
#  12  Cartpole Three Poles and HalfCheetah, seed 1, the default BAE again (bae-diag): on the study's code it
#      logs the charts/bae_* diagnostics over 2M steps, the default's dose beside the variants'
#  13  Procgen starpilot, gae and bae, seed pairs 1-5 to 999,424 steps (61 updates) on --code, each run in the
#      machine's fastest precision (the script's default), a checkpoint after every update; the two lanes
#      take the two runs of a seed side by side
#  14  as block 13 for seed pairs 6-10, then Procgen miner, gae and bae, seed 1 (a learning check); in blocks
#      13-14 a pair whose GAE run started in float32 is continued in float32 (--no-bf16) on any machine
# bae-authors is --method bae --bae-value-target original --aug-low 0.6 --aug-high 1.2. The variants of
# blocks 9-10 span how far BAE moves the advantages from GAE's (charts/bae_advantage_distance):
# bae-m4 --bae-num-augs 4; bae-wide --aug-low 0.2 --aug-high 1.8 (scaling with mean 1); bae-noise
# --aug gaussian_noise --aug-std 1.0 (noise centred on the observation). Blocks 2-11
# run the training scripts of --code DIR (default this checkout), blocks 2-10 for 2M steps: keep one frozen
# commit for the whole comparison (each run logs it) and RUN_DIR outside the checkout. Started
# again with the same RUN_DIR it skips finished runs and resumes the others from their checkpoints.
# Continuous runs save their final model (--save-model). --dry-run prints the commands; --no-check
# spares each sweep.sh call its check of the runs' flags (about 3 s each).
set -euo pipefail

usage() { awk 'NR > 1 && !/^#/ { exit } NR > 1 { sub(/^# ?/, ""); print }' "$0"; }  # the comment above
die() { echo "paper_budget.sh: error: $*" >&2; exit 2; }
value() { [ -n "${2:-}" ] || die "$1 needs a value"; printf '%s\n' "$2"; }  # an option's value, or one error line
dry_run=(); no_check=(); code=$(cd "$(dirname "$0")/.." && pwd)
while [ $# -gt 0 ]; do
  case "$1" in
    --dry-run) dry_run=(--dry-run); shift ;;
    --no-check) no_check=(--no-check); shift ;;
    --code) code=$(value "$@"); shift 2 ;;
    -h|--help) usage; exit 0 ;;
    -*) die "unknown option '$1' (see --help)" ;;
    *) break ;;
  esac
done
[ $# -ge 1 ] || die "give RUN_DIR (see --help)"
run_dir=$1; shift
all_blocks=(1 2 3 4 5 6 7 8 9 10 11 12 13 14)
blocks=("$@"); [ ${#blocks[@]} -gt 0 ] || blocks=("${all_blocks[@]}")
for block in "${blocks[@]}"; do  # all checked before any runs
  known=0; for b in "${all_blocks[@]}"; do [ "$block" = "$b" ] && known=1; done
  [ "$known" = 1 ] || die "unknown block '$block' (choose from ${all_blocks[*]})"
done
sweep="$(cd "$(dirname "$0")" && pwd)/sweep.sh"
common=(--jobs 1 --cpus 1 --run-dir "$run_dir" "${dry_run[@]}" "${no_check[@]}")
frozen=(--code "$code" --total-timesteps 2000000 "${common[@]}")
cheetah=(paper-pybullet --envs HalfCheetahBulletEnv-v0)
quadruped=(paper-dmc --envs dm_control/quadruped-run-v0)
cartpole=(paper-dmc --envs dm_control/cartpole-three_poles-v0)
authors=(--methods bae --label authors "${frozen[@]}" -- --save-model
         --bae-value-target original --aug-low 0.6 --aug-high 1.2)
variants() {  # the three BAE variants of blocks 9-10, seed-major: every variant's seed before the next seed
  for seed in 1 2 3 4 5; do
    "$sweep" "$@" --methods bae --seeds "$seed-$seed" --label m4 "${frozen[@]}" -- --save-model --bae-num-augs 4
    "$sweep" "$@" --methods bae --seeds "$seed-$seed" --label wide "${frozen[@]}" -- --save-model --aug-low 0.2 --aug-high 1.8
    "$sweep" "$@" --methods bae --seeds "$seed-$seed" --label noise "${frozen[@]}" -- --save-model --aug gaussian_noise --aug-std 1.0
  done
}

procgen_rounds=(500000 1000000 1500000 2000000)
keep_round() {  # block 11: wait until each of its runs has reached $1 steps, then keep its model as model_$1.pt
  [ ${#dry_run[@]} -eq 0 ] || return 0
  local name marker
  for seed in 1 2 3 4 5; do
    for method in gae bae; do
      name="starpilot__${method}__$seed"; marker="$run_dir/logs/$name.done"
      until [ -s "$marker" ] && [ "$(cat "$marker")" -ge "$1" ]; do sleep 60; done
      cp -n "$run_dir/$name/model.pt" "$run_dir/$name/model_$1.pt"
    done
  done
}

pairs() {  # blocks 13-14: GAE and BAE of env $1, seeds $2 to $3, to 999,424 steps on --code, side by side; a pair
  # whose GAE run started in float32 (its log's first precision line) stays in float32 on any machine
  local seed pin
  for seed in $(seq "$2" "$3"); do
    pin=(); grep -m1 -s '^precision:' "$run_dir/logs/$1__gae__$seed.log" | grep -q float32 && pin=(--no-bf16)
    "$sweep" paper-procgen --envs "$1" --methods gae,bae --seeds "$seed-$seed" --code "$code" \
      --total-timesteps 1000000 "${common[@]}" -- --save-model --checkpoint-every 1 "${pin[@]}"
  done
}

lane() {  # every block in order, one run at a time
  for block in "${blocks[@]}"; do
    case "$block" in
      1) "$sweep" paper-procgen --envs starpilot --methods gae,bae --seeds 1 --total-timesteps 1000000 "${common[@]}" \
           -- --bf16 ;;
      2) "$sweep" "${cheetah[@]}" --seeds 1-5 "${authors[@]}" ;;
      3) "$sweep" "${cheetah[@]}" --methods gae,bae --seeds 6-10 "${frozen[@]}" -- --save-model
         "$sweep" "${quadruped[@]}" --methods gae,bae --seeds 6-10 "${frozen[@]}" -- --save-model ;;
      4) "$sweep" "${quadruped[@]}" --seeds 1-5 "${authors[@]}" ;;
      5) "$sweep" "${cartpole[@]}" --methods gae,bae --seeds 6-10 "${frozen[@]}" -- --save-model
         "$sweep" "${cartpole[@]}" --seeds 1-5 "${authors[@]}" ;;
      6) "$sweep" "${cartpole[@]}" --methods drac --seeds 4-4 "${frozen[@]}" -- --save-model
         "$sweep" "${cartpole[@]}" --methods rad,drac --seeds 5-5 "${frozen[@]}" -- --save-model
         "$sweep" "${cheetah[@]}" --methods rad,drac --seeds 1-5 "${frozen[@]}" -- --save-model ;;
      7) "$sweep" paper-pybullet --envs MinitaurBulletEnv-v0 --methods gae,bae --seeds 1-5 "${frozen[@]}" -- --save-model ;;
      8) "$sweep" "${quadruped[@]}" --methods rad,drac --seeds 1-5 "${frozen[@]}" -- --save-model ;;
      9) variants "${cartpole[@]}" ;;
      10) variants "${cheetah[@]}" ;;
      11) for total in "${procgen_rounds[@]}"; do  # a round ends when both lanes have finished its runs
            "$sweep" paper-procgen --envs starpilot --methods gae,bae --seeds 1-5 --code "$code" \
              --total-timesteps "$total" "${common[@]}" -- --no-bf16 --save-model
            keep_round "$total"
          done ;;
      12) "$sweep" "${cartpole[@]}" --methods bae --seeds 1 --label diag "${frozen[@]}" -- --save-model
          "$sweep" "${cheetah[@]}" --methods bae --seeds 1 --label diag "${frozen[@]}" -- --save-model ;;
      13) pairs starpilot 1 5 ;;
      14) pairs starpilot 6 10
          pairs miner 1 1 ;;
    esac
  done
}

# Two lanes walk the same list, each run on one core; a run one lane holds (its lock, sweep.sh) the other skips,
# so no core waits for the last run of a block.
if [ ${#dry_run[@]} -gt 0 ]; then lane; exit 0; fi
lane & first=$!
lane & second=$!
status=0
wait $first || status=$?
wait $second || status=$?
exit $status
