"""The Franka Emika Panda: URDF kinematics (:mod:`.robot`), FCL collision checking
(:mod:`.collision`) and the 4-fold-symmetric tabletop scene with IK tasks and canonical maps
(:mod:`.scene`). See docs/franka.md."""
