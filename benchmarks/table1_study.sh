#!/usr/bin/env bash
# The paper's Table I at the quick scale: every method on flat ground and the 15-degree incline.
#
#   bash benchmarks/table1_study.sh OUT_DIR            # then:
#   robonet compare OUT_DIR/*/seed* --by-terrain --reference robonet --markdown --plot table1.png
#
# One run at a time (each co-design run uses the recipe's two evaluation workers): the hand-made
# Ant-v5 design trained for K = 100k with the quick PPO settings (5 seeds), then seeds 0-2 of
# RoboNet, the vanilla GFlowNet, the Transform2Act-style baseline and random search, then RoboNet's
# seeds 3 and 4. Directories are OUT_DIR/TERRAIN-METHOD/seedS, so `robonet compare --by-terrain`
# names the methods robonet, vanilla, t2a, random and ant. Run it again to continue: a finished run
# (summary.json or result.json) is skipped and an unfinished one is resumed.
set -u
out=${1:?usage: table1_study.sh OUT_DIR}
here=$(cd "$(dirname "$0")/.." && pwd)
robonet=${ROBONET:-robonet}
mkdir -p "$out/logs"
printf 'num_envs: 16\nsteps_per_env: 64\ninit_log_std: -1.6\nenv: {max_episode_steps: 250}\n' > "$out/quick_ppo.yaml"

ant() {  # TERRAIN SEED: the quick profile's PPO settings and K, on one core
  local d=$out/$1-ant/seed$2
  [ -f "$d/result.json" ] && return
  $robonet train-design --design ant-v5 --terrain "$1" --steps 100000 --config "$out/quick_ppo.yaml" \
    --seed "$2" --out "$d" > "$out/logs/$1-ant-s$2.log" 2>&1
}

codesign() {  # TERRAIN METHOD SEED [--profile P ...]
  local t=$1 m=$2 s=$3 d=$out/$1-$2/seed$3
  shift 3
  [ -f "$d/summary.json" ] && return
  if [ -d "$d" ]; then
    $robonet resume "$d" > "$out/logs/$t-$m-s$s.log" 2>&1
  else
    $robonet run "$here/recipes/$t.yaml" --profile quick "$@" --seed "$s" --out "$d" \
      --set generator.progress=false > "$out/logs/$t-$m-s$s.log" 2>&1
  fi
}

for s in 0 1 2 3 4; do
  ant flat "$s" & ant incline "$s"; wait
done
for s in 0 1 2; do
  for t in flat incline; do
    codesign "$t" robonet "$s"
    codesign "$t" vanilla "$s" --profile vanilla-gflownet
    codesign "$t" t2a "$s" --profile transform2act
    codesign "$t" random "$s" --profile random-search
  done
done
for s in 3 4; do
  for t in flat incline; do codesign "$t" robonet "$s"; done
done
