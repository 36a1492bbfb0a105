# obs=rgb's schedule on the 2-core CPU machine (the rest of train.* as in bc_rcp.yaml): a
# conv-trunk step of batch 64 takes 0.8 s there (benchmarks/train_throughput.py), so 2000 steps
# (27 minutes) left the demos (10 minutes) and the evaluation (22 minutes) inside the hour
# with robosuite's rendering, before obs.fast_render; docs/results.md "Images" has what it reaches
steps: 2000
warmup_steps: 100   # 5% of the schedule, as for state
