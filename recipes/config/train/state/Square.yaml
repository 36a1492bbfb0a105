# Square with state observations, for RCP and ACT alike (the same budget): with 6000 steps RCP solved
# 42/50 and 41/50 tuning episodes at training seeds 0 and 1 against 33/50 and 34/50 with
# 3000 (docs/results/studies/tuning.md "Tuning on Square")
steps: 6000
warmup_steps: 300   # 5% of the schedule
