# xArm6 tabletop, training tier: franka-medium's layout for the 6-DoF xArm6 (robot: xarm6):
# 32 random 4-fold-symmetric scenes, 17 tasks per training pair (A->B, A->C, A->D), the last of
# each stored as "heldout", 1 task per evaluation pair (B/C/D -> *), 16 experts per task:
# 1,536 training tasks, 96 held-out A tasks, 288 evaluation tasks from B, C and D.
# bf franka-generate --config configs/data/xarm6-medium.yaml --workers 2   (writes data/xarm6-medium)
# Measured: one scene in 298.5 s wall, 134 s CPU (60 tasks, 960 experts; 39 task draws redrawn,
# mostly unreachable gripper-down IK targets; on a loaded 2-core machine), so the 32 scenes take
# about 72 CPU minutes (about 1.3 hours wall with 2 workers on an idle 2-core machine).
name: xarm6-medium
robot: xarm6
seed: 2
scenes: 32
scene: {kind: random, n_motif: 2}
tasks_per_pair: 17
heldout_tasks_per_pair: 1
eval_tasks_per_pair: 1
experts_per_task: 16
waypoints: 64
margin: 0.01
max_task_attempts: 20  # the xArm6 misses some gripper-down targets (IK) more often than the Panda
