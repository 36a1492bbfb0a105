# PickPlaceCan with cameras: 4500 steps solved 25/50 tuning episodes, 9000 solved 39/50
# (docs/results/studies/images.md "PickPlaceCan: tuning runs 1 and 2"); 9000 steps of 0.49 s
# fit the 3-hour budget
steps: 9000
warmup_steps: 450   # 5% of the schedule
