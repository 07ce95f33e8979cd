#!/usr/bin/env bash
# The continuous tasks at the paper's budget (2M steps), stage by stage, two runs at a time.
#
#   scripts/paper_budget.sh [--dry-run] RUN_DIR [STAGE ...]
#
# Stages (default: all, in this order):
#   1  Cartpole Three Poles, then HalfCheetah: gae and bae, seeds 1-5
#   2  Quadruped Run: gae and bae, seeds 1-5
#   3  rad and drac on Cartpole Three Poles and HalfCheetah, seeds 1-5
#   4  Minitaur: gae and bae, seeds 1-3
# Started again with the same RUN_DIR it skips finished runs and resumes the others from
# their checkpoints (scripts/sweep.sh). Keep RUN_DIR outside the checkout, and run one commit
# for the whole comparison: each run logs the commit it ran. --dry-run prints the commands.
set -euo pipefail

dry_run=()
[ "${1:-}" = --dry-run ] && { dry_run=(--dry-run); shift; }
[ $# -ge 1 ] || { sed -n '2,13p' "$0" | sed 's/^# \{0,1\}//' >&2; exit 2; }
run_dir=$1; shift
stages=("$@"); [ ${#stages[@]} -gt 0 ] || stages=(1 2 3 4)
sweep="$(cd "$(dirname "$0")" && pwd)/sweep.sh"
common=(--jobs 2 --run-dir "$run_dir" "${dry_run[@]}")

for stage in "${stages[@]}"; do  # all checked before any runs
  case "$stage" in 1|2|3|4) ;; *) echo "paper_budget.sh: error: unknown stage '$stage' (choose from 1 2 3 4)" >&2; exit 2 ;; esac
done
for stage in "${stages[@]}"; do
  case "$stage" in
    1) "$sweep" paper-dmc --envs dm_control/cartpole-three_poles-v0 --methods gae,bae --seeds 5 "${common[@]}"
       "$sweep" paper-pybullet --envs HalfCheetahBulletEnv-v0 --methods gae,bae --seeds 5 "${common[@]}" ;;
    2) "$sweep" paper-dmc --envs dm_control/quadruped-run-v0 --methods gae,bae --seeds 5 "${common[@]}" ;;
    3) "$sweep" paper-dmc --envs dm_control/cartpole-three_poles-v0 --methods rad,drac --seeds 5 "${common[@]}"
       "$sweep" paper-pybullet --envs HalfCheetahBulletEnv-v0 --methods rad,drac --seeds 5 "${common[@]}" ;;
    4) "$sweep" paper-pybullet --envs MinitaurBulletEnv-v0 --methods gae,bae --seeds 3 "${common[@]}" ;;
  esac
done
