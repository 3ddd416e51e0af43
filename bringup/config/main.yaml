# The main job: `./piano run mouse --config main` (repository root).
# The node graph as separate processes on the default world (mouse, the paper's Fig. 7):
# training episodes, then greedy evaluation, writing metrics.csv, summary.json, tables.npz and
# paths.npz to runs/main/. Keys are `piano run` long option names; the command line wins.
# Sized to finish in under 15 minutes on the 2-core development machine (docs/BENCHMARKS.md,
# "Node graph": about 190 steps/s as separate processes, so at most 105,000 steps here);
# the paper's 1,000 episodes take far longer: pass --episodes 1000 for them.
episodes: 20
eval_episodes: 1
max_steps: 5000
seed: 0
output: runs/main
