# PointMass2D Dense, medium tier: scene diversity at the small tier's trajectory count
# (400 train + 40 unseen scenes, 10 sampled tasks per scene, 20 directed tasks with time
# reversal, 20 experts each: 160,000 training trajectories, as the small tier's 40 x 200 x 20).
# Same generator and seed as configs/data/pointmass2d-small.yaml: scenes and task slots are keyed
# by (seed, split, scene index, slot), so the small tier's 40 training and 10 unseen scenes are
# this tier's first ones (with the small tier's first 10 task slots of each): a planner trained on
# either tier can be evaluated on the small tier's unseen tasks.
# bf generate --config configs/data/pointmass2d-medium.yaml --workers 2 --out data/pointmass2d-medium
# Estimated from 12 of its scenes (bf generate --shard 0/110, then 1/55; 1 worker): 1.5-2.7 CPU s
# per scene, about 17 CPU minutes for the 440 (roughly 9 minutes with 2 workers on 2 free cores);
# on the 2 shared cores under load the same scenes took 6-22 s of wall time each.
name: pointmass2d-medium
seed: 1
scenes: {train: 400, unseen: 40}
tasks_per_scene: 10
experts_per_task: 20
waypoints: 64
margin: 0.01
min_task_distance: 1.0
time_reversal: true
