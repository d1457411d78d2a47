# Franka on MotionBenchMaker-like worlds, medium tier: 200 worlds of each of the five families
# (1,000 shards, one world each; the last 20 of each family held out: split "heldout"),
# 5 tasks per world x 8 experts = 40,000 expert trajectories. Resumable (rerun the command).
# bf franka-generate --config configs/data/franka-worlds-medium.yaml --out data/franka-worlds-medium --workers 2
name: franka-worlds-medium
generator: worlds
seed: 1
families: [table_pick, table_under_pick, box, bookshelf_small, bookshelf_tall]
worlds_per_family: 200
heldout_worlds_per_family: 20
tasks: [bench-grasp, bench-grasp, random-grasp, bench-random, random-random]
experts_per_task: 8
waypoints: 64
margin: 0.01
