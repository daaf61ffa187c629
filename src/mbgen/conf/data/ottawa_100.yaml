defaults:
  - default
  - _self_
# 100 Ottawa-like synthetic grains (mbgen.synth, calibrated to the Sand Atlas Ottawa table); the
# paper's Ottawa-100 data set, made from the seed because no public copy of its scans exists.
name: ottawa_100
source: synthetic
population: ottawa
count: 100
units: um
