# Franka tabletop, small tier (trainable on 2 CPU cores): 4 random 4-fold-symmetric scenes,
# 4 tasks per region pair, 20 experts per task: 48 training tasks from region A, 144 evaluation
# tasks from regions B, C, D.
# bf franka-generate --config configs/data/franka-small.yaml   (writes data/franka-small; ~10 min on one core)
name: franka-small
seed: 1
scenes: 4
scene: {kind: random, n_motif: 2}
tasks_per_pair: 4
experts_per_task: 20
waypoints: 64
margin: 0.01
