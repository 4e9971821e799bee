#!/usr/bin/env bash
# Learning-curve benchmark of issue 4 (paper defaults: start 10 000, fixed entropy scale,
# Pop-Art on). Runs are sequential with one torch thread each; results go to runs/bench/
# and the tables/plots to docs/learning/.
#   scripts/learning_benchmark.sh pendulum   # SAC turn-based, SAC real-time, RTAC: 3 seeds x 20k
#   scripts/learning_benchmark.sh mujoco     # InvertedPendulum-v5, SAC and RTAC: 2 seeds x 30k
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
RTRL=.venv/bin/rtrl
PY=.venv/bin/python
mkdir -p docs/learning
case "${1:-pendulum}" in
pendulum)
    for seed in 0 1 2; do
        $RTRL train sac --preset pendulum-20k --no-real-time --seed $seed --out runs/bench/pendulum/sac-tb-s$seed
        $RTRL train sac --preset pendulum-20k --real-time --seed $seed --out runs/bench/pendulum/sac-rt-s$seed
        $RTRL train rtac --preset pendulum-20k --seed $seed --out runs/bench/pendulum/rtac-rt-s$seed
    done
    $PY -m rtrl.experiments.aggregate \
        "SAC (turn-based E)=runs/bench/pendulum/sac-tb-s*" \
        "SAC (real-time)=runs/bench/pendulum/sac-rt-s*" \
        "RTAC (real-time)=runs/bench/pendulum/rtac-rt-s*" \
        --markdown docs/learning/pendulum-20k.md --plot docs/learning/pendulum-20k.png \
        --title "Pendulum-v1, 3 seeds"
    ;;
mujoco)
    for seed in 0 1; do
        $RTRL train sac --preset mujoco-sanity --seed $seed --out runs/bench/inverted/sac-rt-s$seed
        $RTRL train rtac --preset mujoco-sanity --seed $seed --out runs/bench/inverted/rtac-rt-s$seed
    done
    $PY -m rtrl.experiments.aggregate \
        "SAC (real-time)=runs/bench/inverted/sac-rt-s*" \
        "RTAC (real-time)=runs/bench/inverted/rtac-rt-s*" \
        --markdown docs/learning/inverted-pendulum-30k.md \
        --plot docs/learning/inverted-pendulum-30k.png --title "InvertedPendulum-v5, 2 seeds"
    ;;
*) echo "usage: $0 pendulum|mujoco" >&2; exit 2 ;;
esac
