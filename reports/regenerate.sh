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
  dpreplay replay "$tmp/$s.mcap" -o "$tmp/$s.mcap" > /dev/null
done
dpreplay report results "$tmp"/drift.mcap "$tmp"/tour.mcap "$tmp"/descent.mcap "$tmp"/heading_old.mcap \
  "$tmp"/heading_new.mcap "$tmp"/depth.mcap "$tmp"/depth_rate.mcap "$tmp"/roll_pitch.mcap "$tmp"/force_control.mcap \
  "$tmp"/station_keeping_seabed.mcap "$tmp"/station_keeping_wave_zone.mcap "$tmp"/station_keeping_varying_depth.mcap \
  "$tmp"/forced_disturbance.mcap -o "$out/results.html" --json "$out/results.json"
dpreplay capability -o "$out/capability.png" --failed 5 > /dev/null
rm -rf "$tmp"
