#!/usr/bin/env bash
# The BAE study's report (docs/RESULTS.md, "The study"): its tables, verdicts and dose-response figures,
# made from the committed event files.
#
#   scripts/bae_study_report.sh OUT
#
# OUT/runs gets links to the study's variant runs (docs/results/bae_study/<env>__bae-<variant>__<seed>)
# and, as their baselines, to the committed GAE and BAE seeds 1-10 of docs/results/2M on the same tasks.
# Then, into OUT:
#   scripts/plot.py OUT/runs                          seeds.csv, comparison.csv and .md, the curves
#   scripts/paper_claims.py --variants VARIANTS       claims.csv and .md
#   scripts/bae_diagnostics.py                        diagnostics.csv and runs_dose.png (one point per run),
#                                                     dose.csv and dose.png (one per method and task)
# the diagnostics over the variants' runs, the default's bae-diag runs (docs/results/bae_study/
# <env>__bae-diag__<seed>) and GAE's (at distance 0). A task with no variant run is left out.
set -euo pipefail

usage() { awk 'NR > 1 && !/^#/ { exit } NR > 1 { sub(/^# ?/, ""); print }' "$0"; }  # the comment above
die() { echo "bae_study_report.sh: error: $*" >&2; exit 2; }
case "${1:-}" in
  -h|--help) usage; exit 0 ;;
  ""|-*) die "usage: scripts/bae_study_report.sh OUT" ;;
esac
[ $# -eq 1 ] || die "one OUT folder, got $#"
out=$1
root=$(cd "$(dirname "$0")/.." && pwd)
study=$root/docs/results/bae_study
baselines=$root/docs/results/2M
variants=(bae-m4 bae-wide bae-noise)
py=${PYTHON:-$root/.venv/bin/python}

mkdir -p "$out/runs"
shopt -s nullglob  # a variant or bae-diag run not there is left out
diagnosed=()
for env in HalfCheetahBulletEnv-v0 dm_control-cartpole-three_poles-v0; do
  runs=()
  for variant in "${variants[@]}"; do runs+=("$study/${env}__${variant}__"*); done
  [ ${#runs[@]} -gt 0 ] || continue
  gae=("$baselines/${env}__gae__"{1..10})
  for run in "${runs[@]}" "${gae[@]}" "$baselines/${env}__bae__"{1..10}; do
    [ -d "$run" ] || die "no run folder $run"
    ln -sfn "$run" "$out/runs/$(basename "$run")"
  done
  diagnosed+=("${runs[@]}" "$study/${env}__bae-diag__"* "${gae[@]}")
done
[ ${#diagnosed[@]} -gt 0 ] || die "no study runs in $study"

"$py" "$root/scripts/plot.py" "$out/runs" --out "$out"
"$py" "$root/scripts/paper_claims.py" "$out" --variants "${variants[@]}"
"$py" "$root/scripts/bae_diagnostics.py" "${diagnosed[@]}" --csv "$out/diagnostics.csv" \
  --figure "$out/runs_dose.png" --comparison "$out/comparison.csv" --dose-figure "$out/dose.png" \
  --dose-csv "$out/dose.csv"
