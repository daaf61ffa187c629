# NLopt global algorithm instead of the GA, then the same gradient search.
# Pick the algorithm with `serializer=nlopt serializer.optimizer.algorithm=GN_ISRES`.
defaults:
  - default
  - _self_
init: random
optimizer:
  name: nlopt
  algorithm: GN_CRS2_LM
  local: LD_LBFGS
  maxeval: 4000
