# PointMass2D Dense, paper tier: the paper's scale (150 train + 50 unseen scenes), for a bigger
# machine. Split it across n machines with --shard i/n, copy all shard-*.npz into one directory
# and run the same command once more there (without --shard) to write manifest.json.
# bf generate --config configs/data/pointmass2d-paper.yaml --workers 16 --shard 0/4 --out data/pointmass2d-paper
name: pointmass2d-paper
seed: 2
scenes: {train: 150, unseen: 50}
tasks_per_scene: 500
experts_per_task: 20
waypoints: 64
margin: 0.01
min_task_distance: 1.0
time_reversal: true
