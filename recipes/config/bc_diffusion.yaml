# python recipes/bc_diffusion.py env=Lift  (Diffusion Policy: the demos, steps, seeds and evaluation
#                                           of bc_rcp.yaml; its own optimiser and execution)
defaults:
  - bc_rcp
  - override model: dp
  - _self_

train:                # Chi et al.'s defaults, the start of DP's tuning (docs/results/studies/tuning.md)
  lr: 1.0e-4
  weight_decay: 1.0e-6
  betas: [0.95, 0.999]
  ema_decay: 0.999    # Chi et al. act with a moving average of the weights (theirs warms up to 0.9999)

eval:
  execution: open_loop  # DP's own: the 8 actions from the current step of each 16-step chunk, then a new one
