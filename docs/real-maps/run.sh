#!/bin/bash
# The real-map evaluation of docs/real-maps.md, from the repository root, re-runnable unchanged
# with a new classifier (the models are made by `swarm classifier dataset` + `train`: replace
# those two steps by the new pipeline and run the rest as it is).
#
#   bash docs/real-maps/run.sh [maps|models|eval|big|all]     (default: all)
#
# Output: runs/real-maps/{global,pose}/results.md (both maps, single / coop / oracle, seeds
# 3100-3109, 5 robots, 400 steps), runs/real-maps/big/results.md (every fusion mode to the end on
# the 1 x 2 km full import and on a 10,000-building 5 km synthetic city). Long: each model takes
# about an hour of one core (dataset + train), a 400-step eval run 10-30 s (a cloud that never
# converges, as on the big maps, up to 90 s); --jobs 2 under nice on this 2-core machine.
set -euo pipefail
what=${1:-all}
JOBS=${JOBS:-2}
SEEDS=${SEEDS:-3100-3109}
BIG_STEPS=${BIG_STEPS:-400}
MAPS=runs/helsinki-map.json,runs/kotka-map.json
MODELS=runs/helsinki-cnn.pt,runs/kotka-cnn.pt
mkdir -p runs/real-maps

if [[ $what == maps || $what == all ]]; then
  # the robots' district (--route-length-m L: a square of side L/4 at the buildings' median, the
  # landmarks chosen in it, the route through them): small enough that every stretch a 400-step
  # run drives has a landmark in range (`swarm map import` warns when one has none); the
  # particles' search space is still the whole crop
  swarm map import tests/fixtures/osm/helsinki_centre.geojson --out runs/helsinki-map.json \
    --landmarks 24 --crop=-300,-650,400,50 --clearance-m 5 --route-length-m 1200
  swarm map import tests/fixtures/osm/kotka_district.geojson --out runs/kotka-map.json \
    --landmarks 24 --crop=-470,-80,230,620 --clearance-m 5 --route-length-m 1000
  # the whole 1.0 x 2.1 km extract, no crop
  swarm map import tests/fixtures/osm/kotka_district.geojson --out runs/kotka-full.json --landmarks 24
  python -c "import json; from deploy.bench.map_import import synthetic_osm; \
json.dump(synthetic_osm(10000, 5000.0), open('runs/synth5km.geojson', 'w'))"
  swarm map import runs/synth5km.geojson --out runs/synth5km-map.json --landmarks 24
fi

if [[ $what == models || $what == all ]]; then
  # a model's card is <model>.json: keep model names apart from map names
  for name in helsinki kotka; do
    swarm classifier dataset --map runs/$name-map.json --out runs/$name-data
    swarm classifier train --data runs/$name-data --map runs/$name-map.json --out runs/$name-cnn.pt
  done
  # the big maps only have to run to the end: an untrained CNN of the right shape for each
  python - <<'PY'
import torch
from agent.classifier.dataset import class_names_for
from agent.classifier.model import CnnArchitecture, LandmarkCnn, save_model
from world.map_file import load_map
for name in ("kotka-full", "synth5km"):
    city = load_map(f"runs/{name}.json" if name == "kotka-full" else f"runs/{name}-map.json")
    names = class_names_for(city)
    torch.manual_seed(0)
    card = {"map_id": city.map_id, "map_name": city.name, "class_names": names}
    save_model(LandmarkCnn(CnnArchitecture(n_classes=len(names))), card, f"runs/{name}-cnn.pt")
PY
fi

if [[ $what == eval || $what == all ]]; then
  nice -n 10 swarm experiment --map $MAPS --model $MODELS --seeds $SEEDS \
    --fusion single,coop,oracle --jobs $JOBS --out runs/real-maps/global
  nice -n 10 swarm experiment --map $MAPS --model $MODELS --seeds $SEEDS \
    --fusion single,coop,oracle --initial-pose formation --initial-sigma 10,0.2 \
    --jobs $JOBS --out runs/real-maps/pose
fi

if [[ $what == big || $what == all ]]; then
  # the untrained CNNs have no fusion calibration in their cards: the config's exponents instead
  printf '[agent.fusion]\ncalibration = "off"\n' > runs/real-maps/calibration-off.toml
  nice -n 10 swarm experiment --map runs/kotka-full.json,runs/synth5km-map.json \
    --model runs/kotka-full-cnn.pt,runs/synth5km-cnn.pt --seeds 3190 --steps $BIG_STEPS \
    --fusion single,nbc,wnbc,coop,oracle --config runs/real-maps/calibration-off.toml \
    --jobs $JOBS --out runs/real-maps/big
fi
