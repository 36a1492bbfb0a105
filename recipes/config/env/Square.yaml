name: NutAssemblySquare
robot: Panda
action_space: joint_position
horizon: 500
proprio_keys: [robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos]  # the anchor joins as the proprio token; no joint velocities on Square: docs/results/studies/tuning.md "Without joint velocities"
object_keys: [object-state]
