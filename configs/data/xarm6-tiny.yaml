# xArm6 tabletop, tiny tier: the franka-tiny layout for the 6-DoF xArm6 (robot: xarm6), for
# smoke tests (bf fit --trainer.fast_dev_run true) and the 20-step check of docs/architecture.md.
# bf franka-generate --config configs/data/xarm6-tiny.yaml --out data/xarm6-tiny
# Training tasks start in region A; each evaluation pair is a quarter turn of a training pair.
name: xarm6-tiny
robot: xarm6
seed: 0
scenes: 1
scene: {kind: default}
train_pairs: [AB, AC, AD]
eval_pairs: [BC, CA, DC]
tasks_per_pair: 1
experts_per_task: 4
waypoints: 64
margin: 0.01
