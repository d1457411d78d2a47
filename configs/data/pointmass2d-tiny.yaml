# PointMass2D Dense, tiny tier: the committed test fixture (fixtures/data/pointmass2d-tiny).
# bf generate --config configs/data/pointmass2d-tiny.yaml --out fixtures/data/pointmass2d-tiny
name: pointmass2d-tiny
seed: 0
scenes: {train: 4, unseen: 2}
tasks_per_scene: 3        # sampled tasks per scene; time reversal doubles them
experts_per_task: 8
waypoints: 64
margin: 0.01
min_task_distance: 1.0
time_reversal: true
