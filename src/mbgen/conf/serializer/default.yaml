# grain -> metaball avatar (paper Appendix A). Refined by the serialize stage issue.
n: 40
m: 2000
seed: ${seed}
