name: TwoArmTransport  # robomimic's "Transport": the hammer from robot 0's lidded bin into robot 1's target bin, the trash into the trash bin
robot: Panda  # two of it, facing each other across two tables (robosuite's "opposed")
action_space: joint_position  # per robot, robot0 first: [arm0 7, gripper0, arm1 7, gripper1]
horizon: 1000
proprio_keys: [robot0_eef_pos, robot0_eef_quat, robot0_gripper_qpos, robot0_joint_vel, robot1_eef_pos, robot1_eef_quat, robot1_gripper_qpos, robot1_joint_vel]  # as TwoArmHandover's
object_keys: [object-state]
