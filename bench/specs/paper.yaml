# The README's "Realistic-world benchmark" tables: every MPC of the registry on chirp (the
# paper's 600 episodes on unseen payloads, direct mode), the figure eight (0.3 / 1.3 / 2.3 kg)
# and pick-place (robot mode, the paper's 1 kHz law), evaluation seed 7 (the data's is 0).
# The same evaluations as `bench/bench_realistic.py --run R --out OUT --envs 30 --trajs 20`.
#
#   cadelac benchmark bench/specs/paper.yaml --run main=R --out runs/benchmark/paper
#
# R: `cadelac collect --config deviations --out paper_realistic.h5` then
#    `cadelac train --config deviations --data paper_realistic.h5 --run R --preset quick`
#    (the README's tables were measured with the project's defaults before issue 13, which
#    `--config deviations` restores; without it the commands train the current defaults).
description: realistic-world benchmark of the README (600 chirp episodes, lemniscate, pick-place)
world: realistic
horizon: 12
seeds: [7]
runs:
  main: runs/paper_realistic
controllers:
  - nominal
  - ekf-paper
  - ekf
  - rls
  - oracle
  - cadelac
scenarios:
  chirp: {envs: 30, trajs: 20}
  lemniscate: {}
  pick-place: {}
settings:
  default: {}
