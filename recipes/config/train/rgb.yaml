# obs=rgb's schedule on the 2-core CPU machine (the rest of train.* as in bc_rcp.yaml): with 32
# keypoint tokens per camera a conv-trunk step of batch 64 takes 0.49 s there (0.87 s with the
# map's tokens, docs/results/train_throughput_keypoints.json), and a tuning run of 4500 steps
# trained in 2431 s and evaluated in 159 s (docs/results/studies/images.md "Lift: tuning runs 1
# to 3"): with 5 minutes of demos that is 48 minutes end to end, and a weak policy's evaluation
# (every episode to the horizon, about 15 minutes) still ends inside the hour
defaults:
  - _self_
  - optional rgb@_here_: ${env}  # train/rgb/<env>.yaml: a task's own camera schedule, if it has one
steps: 4500
warmup_steps: 225   # 5% of the schedule, as for state
