# Franka on MotionBenchMaker-like worlds, tiny tier (CI, seconds): one world of each family,
# two tasks per world (the benchmark start to a grasp; a random start to a grasp), 2 experts each.
# bf franka-generate --config configs/data/franka-worlds-tiny.yaml --out data/franka-worlds-tiny
name: franka-worlds-tiny
generator: worlds
seed: 0
families: [table_pick, table_under_pick, box, bookshelf_small, bookshelf_tall]
worlds_per_family: 1
heldout_worlds_per_family: 0
tasks: [bench-grasp, random-grasp]
experts_per_task: 2
waypoints: 64
margin: 0.01
