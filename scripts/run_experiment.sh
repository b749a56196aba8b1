#!/usr/bin/env bash
# The paper's whole experiment on one bag, through the ROS nodes (docs/experiment.md):
#   scripts/run_experiment.sh BAG [CONFIG] [relacc-experiment options...]
# e.g. scripts/run_experiment.sh bags/demo-600s
#      scripts/run_experiment.sh bags/rtk config/experiment.yaml --jobs 2
#      scripts/run_experiment.sh bags/demo-600s config/experiment.yaml --batch     (no ROS, same numbers)
# CONFIG defaults to config/experiment.yaml.  Results: results/<bag>-<UTC time>/ (report.md, CSVs,
# figures, MCAP recordings, run.json).  Exit status: 0 ok, 1 a node or chain failed, 2 bad input,
# 130 interrupted.  On a real ROS 2 installation the same is
#   ros2 run relacc_analyzer relacc-experiment BAG --config CONFIG
set -e
top="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if [ $# -lt 1 ] || [ "$1" = "-h" ] || [ "$1" = "--help" ]; then
    sed -n '2,10p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'
    [ $# -lt 1 ] && exit 2 || exit 0
fi
bag=$1; shift
config=$top/config/experiment.yaml
if [ $# -gt 0 ] && [ "${1#-}" = "$1" ]; then config=$1; shift; fi
exec "$top/scripts/ws-env" relacc-experiment "$bag" --config "$config" "$@"
