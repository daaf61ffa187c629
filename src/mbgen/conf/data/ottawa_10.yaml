defaults:
  - default
  - _self_
# 10 Ottawa-like synthetic grains (mbgen.synth, calibrated to the Sand Atlas Ottawa table); the
# paper's Ottawa-10 data set, made from the seed because no public copy of its scans exists.
name: ottawa_10
source: synthetic
population: ottawa
count: 10
units: um
