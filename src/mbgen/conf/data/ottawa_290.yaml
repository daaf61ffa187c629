defaults:
  - default
  - _self_
# 290 Ottawa-like synthetic grains (mbgen.synth, calibrated to the Sand Atlas Ottawa table); the
# paper's Ottawa-290 data set, made from the seed because no public copy of its scans exists.
name: ottawa_290
source: synthetic
population: ottawa
count: 290
units: um
