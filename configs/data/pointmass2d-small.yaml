# PointMass2D Dense, small tier: the CPU benchmark (40 train + 10 unseen scenes).
# bf generate --config configs/data/pointmass2d-small.yaml --workers 2 --out data/pointmass2d-small
# 100 sampled tasks per scene, 200 directed tasks with time reversal, 20 experts each.
name: pointmass2d-small
seed: 1
scenes: {train: 40, unseen: 10}
tasks_per_scene: 100
experts_per_task: 20
waypoints: 64
margin: 0.01
min_task_distance: 1.0
time_reversal: true
