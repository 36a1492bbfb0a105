# obs=rgb's schedule on the 2-core CPU machine (the rest of train.* as in bc_rcp.yaml): a
# conv-trunk step of batch 64 takes 0.82 s there; a run with 2000 steps and fast rendering took
# 44 minutes end to end (demos 5, training 27, evaluation 12), so 2800 steps keep the worst case
# (every evaluation episode to the horizon) inside the hour; docs/results.md "Images" has what it reaches
steps: 2800
warmup_steps: 140   # 5% of the schedule, as for state
