# Franka tabletop, tiny tier: the committed test fixture (fixtures/data/franka-tiny).
# python fixtures/data/make_franka_tiny.py  (or: bf franka-generate --config configs/data/franka-tiny.yaml --out fixtures/data/franka-tiny)
# Training tasks start in region A; each evaluation pair is a quarter turn of a training pair
# (BC = 90 deg of AB, CA = 180 deg of AC, DC = 270 deg of AD).
name: franka-tiny
seed: 0
scenes: 1
scene: {kind: default}
train_pairs: [AB, AC, AD]
eval_pairs: [BC, CA, DC]
tasks_per_pair: 1
experts_per_task: 4
waypoints: 64
margin: 0.01
