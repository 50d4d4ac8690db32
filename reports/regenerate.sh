#!/bin/sh
# Regenerates the example reports in this folder from simulated sea trials:
# the ch. 8 plan, every ch. 8 scenario simulated, ingested, replayed and judged.
#   sh reports/regenerate.sh            (from the repository root, after pip install -e .)
set -e
out=${1:-reports}
tmp=$(mktemp -d)
mkdir -p "$out"
dpreplay report plan -o "$out/plan.html"
dpreplay report plan -o "$out/plan.md"
for s in drift tour descent heading_old heading_new depth depth_rate roll_pitch force_control \
         station_keeping_seabed station_keeping_wave_zone station_keeping_varying_depth forced_disturbance; do
  dpreplay simulate "$s" -o "$tmp/$s.log" --run "$tmp/$s.mcap" --seed 1 > /dev/null
  dpreplay replay "$tmp/$s.mcap" -o "$tmp/$s-replayed.mcap" > /dev/null
done
dpreplay report results "$tmp"/drift-replayed.mcap "$tmp"/tour-replayed.mcap "$tmp"/descent-replayed.mcap "$tmp"/heading_old-replayed.mcap \
  "$tmp"/heading_new-replayed.mcap "$tmp"/depth-replayed.mcap "$tmp"/depth_rate-replayed.mcap "$tmp"/roll_pitch-replayed.mcap "$tmp"/force_control-replayed.mcap \
  "$tmp"/station_keeping_seabed-replayed.mcap "$tmp"/station_keeping_wave_zone-replayed.mcap "$tmp"/station_keeping_varying_depth-replayed.mcap \
  "$tmp"/forced_disturbance-replayed.mcap -o "$out/results.html" --json "$out/results.json"
dpreplay capability -o "$out/capability.png" --failed 5 > /dev/null
rm -rf "$tmp"
