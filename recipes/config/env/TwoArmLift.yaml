name: TwoArmLift
robot: Panda  # two of it, facing each other across the table (robosuite's "opposed")
action_space: joint_position  # per robot, robot0 first: [arm0 7, gripper0, arm1 7, gripper1]
horizon: 300
proprio_keys: [robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos, robot0_joint_vel, robot1_eef_pos, robot1_eef_quat, robot1_gripper_qpos, robot1_joint_vel]  # the anchor joins as the proprio token; joint velocities: docs/results/studies/tuning.md "Joint velocities (Stack)"
object_keys: [object-state]
rcp_defaults:  # RCPConfig fields for RCP on this task (model.overrides win): the arms' joints decode as offsets from each segment's start anchor, the grippers stay absolute; chosen on 400 tuning episodes (docs/results/studies/tuning.md "TwoArmLift on 200 tuning episodes")
  start_residual: true
  residual_dims: [0, 1, 2, 3, 4, 5, 6, 8, 9, 10, 11, 12, 13, 14]
