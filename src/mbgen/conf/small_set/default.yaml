# Small sets (mbgen.config.SmallSetConfig): a set of at most max_parents scans is trained and drawn with these instead of the train / generate
# settings as composed (mbgen.config.for_parents; the stages log what they changed, the model records it).
# On a few dozen grains the VAE learns its parents as a lookup: the composed draw rejects 38-48 % of draws
# as copies on the 10- and 20-grain sets and the kept clones sit near their parents. Stopped on novelty,
# drawn from N(0, I) with the factors read through z, and chosen from a pool with 1.25 x wider factors,
# 3-7 % are rejected on 10, 20 and 24 scans (3 seeds each), the clones sit farther from their parents
# (shape NN ratio 0.65-0.76 against 0.46-0.59), every std error is within 10 % on 20 and 24 scans, and
# ottawa_10's CSF spread was 16 % short (13 % composed), which the stretches below bring to 6 %. From 50 scans on that draw's clones come out
# rounder (C mean +0.5 to +0.7 %) and KS tells C apart in some seeds; the bar sits between 24 and 50
# (experiments/small_data, "Small sets: stopped on novelty, a wider pool"). 0: every set as composed.
# A model trained as composed is drawn as composed (the generate stage reads the model's record)
max_parents: 30
# train.novelty_stop.enabled, its checks drawing as prior / factors below
novelty_stop: true
inactive: park
prior: standard
factors: conditional
select_spread: 1.25
# a set of at most stretch_max_parents scans (and at most max_parents) is also trained with `stretches` copies of each grain stretched
# along its principal axes (train.augment.stretches, at train.augment.stretch), so that the decoder learns to
# make the flat and elongated grains: over 3 seeds CSF's std error -15.8 -> -5.9 % on ottawa_10 and
# -9.5 -> -1.5 % on cobble_20, C's +9.9 -> +1.3 % on cobble_20 (10 of the paper's 12 cells, 8 before), at
# 3-6 % of draws rejected and about twice the training steps. On the 24-grain default data the C spread went too
# wide (+19 / +17 / -8 % by seed) and training to 15,000-18,000 steps, so 20 (experiments/small_data,
# "Stretched copies for the smallest sets"); 0 stretches: none for any set
stretches: 9
stretch_max_parents: 20
