name: TwoArmHandover
robot: Panda  # two of it, facing each other across the table (robosuite's "opposed")
action_space: joint_position  # per robot, robot0 first: [arm0 7, gripper0, arm1 7, gripper1]
horizon: 600
proprio_keys: [robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos, robot0_joint_vel, robot1_eef_pos, robot1_eef_quat, robot1_gripper_qpos, robot1_joint_vel]  # the anchor joins as the proprio token; joint velocities: docs/results/studies/tuning.md "Joint velocities (Stack)"
object_keys: [object-state]
