#!/bin/sh
# The vae_size runs: train -> generate -> evaluate -> prior_check on avatars an earlier run serialized.
#   experiments/vae_size/run.sh "NAME DATA SOURCE_RUN STEPS [override ...]" ...
# e.g. experiments/vae_size/run.sh "c20_s20k cobble_20 outputs/paper_cobble_20 20000" \
#                                  "o100_s20k_feat ottawa_100 outputs/paper_ottawa_100 20000 train.standardize=feature"
# SOURCE_RUN is a run folder with segment/ and serialize/ (e.g. from `mbgen data=cobble_20`); they are
# copied, so serialize is not fitted again. Runs go to $OUT (default ./outputs), tracking to $URI.
set -e
PY=${PY:-python}
OUT=${OUT:-$PWD/outputs}
URI=${URI:-sqlite:///$PWD/mlflow.db}
one() {
  name=$1; data=$2; src=$3; steps=$4; shift 4
  d=$OUT/$name
  mkdir -p "$d"
  [ -d "$d/serialize" ] || cp -r "$src/segment" "$src/serialize" "$d/"
  $PY -m mbgen.cli "stages=[train,generate,evaluate,prior_check]" data=$data run_dir="$d" progress=false \
     train.steps=$steps tracking.uri="$URI" +tracking.tags.study=vae_size "$@" > "$d.log" 2>&1
  echo "$name done $(date +%T)"
}
for spec in "$@"; do eval one $spec; done
