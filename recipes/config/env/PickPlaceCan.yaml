name: PickPlaceCan
robot: Panda
action_space: joint_position
horizon: 500
proprio_keys: [robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos, robot0_joint_vel]  # the anchor joins as the proprio token; joint velocities: docs/results/studies/tuning.md "Joint velocities (Stack)"
object_keys: [object-state]
