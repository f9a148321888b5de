# A benchmark small enough for the tests: two controllers on four short chirp episodes.
#   cadelac benchmark bench/specs/tiny.yaml --dry-run
description: tiny benchmark for the tests
world: realistic
seeds: [3]
controllers:
  - lqr
  - nominal
scenarios:
  chirp: {envs: 2, trajs: 2, duration: 0.3}
