# PointMass2D Dense, a modest tier for the first recipe-lever runs of issue 11 (docs/training.md,
# "First lever runs"): 100 train + 10 unseen scenes, 10 sampled tasks per scene (20 directed tasks
# with time reversal), 16 experts each: 32,000 training trajectories, made in minutes on one core.
# Same generator and seed as configs/data/pointmass2d-small.yaml (scenes and task slots are keyed by
# (seed, split, scene index, slot)), so its 40 first training scenes and its 10 unseen scenes are
# the small tier's, and the small tier's planners can be scored on this tier's unseen split.
# bf generate --config configs/data/pointmass2d-levers.yaml --workers 1 --out /work/levers-data
name: pointmass2d-levers
seed: 1
scenes: {train: 100, unseen: 10}
tasks_per_scene: 10
experts_per_task: 16
waypoints: 64
margin: 0.01
min_task_distance: 1.0
time_reversal: true
