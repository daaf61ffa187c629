#!/bin/sh
# The paper's study (experiment=paper_datasets), train -> prior_check only, on the avatars that
# earlier runs serialized (their segment/ and serialize/ are copied, so serialize is not fitted again):
#   experiments/paper_datasets/rerun_from_avatars.sh "cobble_20 OLD_RUN" "ottawa_100 OLD_RUN" ...
# Runs go to $OUT/paper_<data> (default ./outputs), tracking to $URI.
PY=${PY:-python}
OUT=${OUT:-$PWD/outputs}
URI=${URI:-sqlite:///$PWD/mlflow.db}
one() { # data source_run
  d=$OUT/paper_$1
  mkdir -p "$d"
  [ -d "$d/serialize" ] || cp -r "$2/segment" "$2/serialize" "$d/"
  $PY -m mbgen.cli experiment=paper_datasets "stages=[train,generate,evaluate,prior_check]" data=$1 run_dir="$d" \
     progress=false tracking.uri="$URI" > "$d.log" 2>&1
  echo "$1 done rc=$? $(date +%T)"
}
for spec in "$@"; do eval one $spec; done
