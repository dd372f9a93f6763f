#!/usr/bin/env bash
# The paper's Table I at the quick scale: every method on flat ground and the 15-degree incline.
#
#   bash studies/table1_study.sh OUT_DIR [RECORD_DIR]   # then:
#   robonet compare RECORD_DIR/*/seed* --by-terrain --reference robonet --markdown --plot table1.png
#
# What it measures: the best design's return and forward distance after the final stage's
# K = 100k-step training, per method and terrain, over seeds; read the output with the
# `robonet compare --by-terrain` line above (mean ± s.e. per method, then RoboNet minus each
# other method with its pooled s.e. and seed-for-seed wins). The script itself prints nothing
# but the runs' logs under OUT_DIR/logs. studies/table1/README.md describes the recorded study.
#
# One run at a time (each co-design run uses the recipe's two evaluation workers): the hand-made
# Ant-v5 design trained for K = 100k with the quick PPO settings (5 seeds), then seeds 0-2 of
# RoboNet, the vanilla GFlowNet and random search on both terrains with the Transform2Act-style
# baseline (the longest runs) last in each seed, then seeds 3 and 4 of RoboNet and the vanilla
# GFlowNet. Directories are OUT_DIR/TERRAIN-METHOD/seedS, so `robonet compare --by-terrain` names
# the methods robonet, vanilla, t2a, random and ant. Run it again to continue: a finished run
# (summary.json or result.json) is skipped and an unfinished one is resumed.
#
# RECORD_DIR (default: studies/table1/records of this checkout; '' for none) keeps what the
# tables and figures are made of, run by run as each finishes: its config.yaml, summary.json and
# metrics.csv (result.json of an Ant-v5 training), in the same TERRAIN-METHOD/seedS layout.
# `robonet compare` reads those files only, so the table survives the run directories (archives,
# checkpoints and weights stay in OUT_DIR). A run whose record is there is not run again, so the
# study continues in a fresh OUT_DIR too (with the default RECORD_DIR, the recorded study is
# complete and nothing runs: give a new RECORD_DIR to make the study again).
#
# Before each co-design run starts or resumes, benchmarks/host_speed.py appends the host's speed
# (raw Ant-v5 mj_step steps/s on one core and on every core at once) to the run's host.jsonl, which
# the record keeps: wall times of runs made on different hosts compare only through it.
#
# While OUT_DIR/PAUSE exists the script waits before starting its next run (the cores are free for
# something else, and no run's wall time counts the wait).
#
# EDITION=2 makes Table I's second edition, which measures designs rather than single trainings:
# every run reports its best design's quality (the mean of 3 more K-trainings that choose nothing),
# the recipes run as they ship (finalists from the whole search, a second look), the paper's
# Algorithm 1 is its own row (--profile paper-algorithm1, method `algorithm1`), the active sampler
# another (--profile active), and the Ant-v5 row is `train-design --seeds 3` (OUT_DIR/TERRAIN-ant/seedS
# trains seeds 3S..3S+2 and writes quality.json). Its RECORD_DIR defaults to
# studies/table1/second-edition. Order: the Ant-v5 row, then seed by seed RoboNet, random search
# and the active sampler (seeds 0-4 for RoboNet and random search, 0-2 for the active sampler),
# then the active sampler with a hill-climb on its acquisition (generator.active.climb=4, method
# active-climb, seeds 0-2), then Algorithm 1, the vanilla GFlowNet and the Transform2Act-style
# baseline (seeds 0-2). Its co-design runs also measure the best-so-far design's quality after
# 25 % and 50 % of the candidate timesteps (final.efficiency_points, charged to nobody), for the
# sample-efficiency figure.
#
# Environment: ROBONET (default: robonet) and PYTHON (default: python) name the commands it runs.
set -u
here=$(cd "$(dirname "$0")/.." && pwd)
usage() {  # the header above, without its first line and the comment marks
  sed -n '2,/^set -u$/p' "$0" | sed -e '$d' -e 's/^# \{0,1\}//'
}
case ${1:-} in
  -h|--help) echo "usage: bash studies/table1_study.sh OUT_DIR [RECORD_DIR]"; echo; usage; exit 0 ;;
  "") echo "usage: bash studies/table1_study.sh OUT_DIR [RECORD_DIR]   (-h for help)" >&2; exit 2 ;;
esac
out=$1
edition=${EDITION:-1}
case $edition in 1) default_records=records ;; 2) default_records=second-edition ;;
  *) echo "EDITION=$edition is not allowed; give 1 or 2" >&2; exit 2 ;; esac
record_dir=${2-$here/studies/table1/$default_records}
robonet=${ROBONET:-robonet}
python=${PYTHON:-python}
mkdir -p "$out/logs"
printf 'num_envs: 16\nsteps_per_env: 64\ninit_log_std: -1.6\nenv: {max_episode_steps: 250}\n' > "$out/quick_ppo.yaml"

record() {  # RUN_DIR: copy a finished run's record to RECORD_DIR/TERRAIN-METHOD/seedS
  [ -n "$record_dir" ] || return 0
  local to=$record_dir/$(basename "$(dirname "$1")")/$(basename "$1") f
  mkdir -p "$to"
  for f in config.yaml summary.json metrics.csv result.json quality.json host.jsonl; do
    [ -f "$1/$f" ] && cp "$1/$f" "$to/$f"
  done
  return 0
}

recorded() {  # RUN_DIR FILE: is the run's record in RECORD_DIR?
  [ -n "$record_dir" ] && [ -f "$record_dir/$(basename "$(dirname "$1")")/$(basename "$1")/$2" ]
}

wait_while_paused() {
  while [ -f "$out/PAUSE" ]; do sleep 20; done
}

host_speed() {  # RUN_DIR: append this host's speed to RUN_DIR/host.jsonl
  mkdir -p "$1"
  $python "$here/benchmarks/host_speed.py" >> "$1/host.jsonl" 2>/dev/null || true
}

ant() {  # TERRAIN SEED: the quick profile's PPO settings and K, on one core
  local d=$out/$1-ant/seed$2 done=result.json
  local seeds=(--seed "$2")
  [ "$edition" = 2 ] && { done=quality.json; seeds=(--seed $((3 * $2)) --seeds 3); }
  recorded "$d" "$done" && return
  wait_while_paused
  if [ ! -f "$d/$done" ]; then
    $robonet train-design --design ant-v5 --terrain "$1" --steps 100000 --config "$out/quick_ppo.yaml" \
      "${seeds[@]}" --out "$d" --overwrite > "$out/logs/$1-ant-s$2.log" 2>&1
  fi
  [ -f "$d/$done" ] && record "$d"
}

codesign() {  # TERRAIN METHOD SEED [--profile P ...]
  local t=$1 m=$2 s=$3 d=$out/$1-$2/seed$3
  shift 3
  local extra=()   # the second edition measures the sample-efficiency points too (charged to nobody)
  [ "$edition" = 2 ] && extra=(--set "final.efficiency_points=[0.25,0.5]")
  recorded "$d" summary.json && return
  wait_while_paused
  if [ -f "$d/summary.json" ]; then
    :
  elif [ -f "$d/config.yaml" ]; then
    host_speed "$d"
    $robonet resume "$d" > "$out/logs/$t-$m-s$s.log" 2>&1
  else
    host_speed "$d"
    $robonet run "$here/recipes/$t.yaml" --profile quick "$@" --seed "$s" --out "$d" \
      --set generator.progress=false "${extra[@]}" > "$out/logs/$t-$m-s$s.log" 2>&1
  fi
  [ -f "$d/summary.json" ] && record "$d"
}

for s in 0 1 2 3 4; do
  ant flat "$s" & ant incline "$s"; wait
done
if [ "$edition" = 2 ]; then
  for s in 0 1 2 3 4; do
    for t in flat incline; do
      codesign "$t" robonet "$s"
      codesign "$t" random "$s" --profile random-search
      [ "$s" -le 2 ] && codesign "$t" active "$s" --profile active
    done
  done
  for s in 0 1 2; do   # the active sampler with a hill-climb on its acquisition (docs/generator.md)
    for t in flat incline; do
      codesign "$t" active-climb "$s" --profile active --set generator.active.climb=4
    done
  done
  for s in 0 1 2; do
    for t in flat incline; do
      codesign "$t" algorithm1 "$s" --profile paper-algorithm1
      codesign "$t" vanilla "$s" --profile vanilla-gflownet
      codesign "$t" t2a "$s" --profile transform2act
    done
  done
  exit 0
fi
for s in 0 1 2; do
  for t in flat incline; do
    codesign "$t" robonet "$s"
    codesign "$t" vanilla "$s" --profile vanilla-gflownet
    codesign "$t" random "$s" --profile random-search
  done
  for t in flat incline; do codesign "$t" t2a "$s" --profile transform2act; done   # the longest runs last
done
for s in 3 4; do
  for t in flat incline; do
    codesign "$t" robonet "$s"
    codesign "$t" vanilla "$s" --profile vanilla-gflownet
  done
done
