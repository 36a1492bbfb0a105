# python recipes/bc_diffusion.py env=Lift  (Diffusion Policy: the demos, steps, seeds and evaluation
#                                           of bc_rcp.yaml; its own optimiser and execution)
defaults:
  - bc_rcp
  - override model: dp
  - _self_

train:                # Chi et al.'s optimiser, but the learning rate (docs/results/studies/tuning.md "Diffusion Policy (Lift)")
  lr: 1.0e-3          # Chi et al.: 1e-4 for thousands of epochs; 3000 steps here need 1e-3 (98/100 tuning episodes on Lift)
  weight_decay: 1.0e-6
  betas: [0.95, 0.999]
  ema_decay: 0.9999   # Chi et al.'s moving average of the weights, which acts: at most 0.9999,
  ema_power: 0.75     # warmed up as 1 - n**-0.75 at update n (0.9975 at n = 3000)

eval:
  execution: open_loop  # DP's own: the 8 actions from the current step of each 16-step chunk, then a new one
  sampler: ddim         # ddim | ddpm | null (the model's: DDPM over its 100 timesteps), from the same weights;
  inference_steps: 10   # DDIM steps (Chi et al. deploy with 10); DDPM-100: eval.sampler=ddpm eval.inference_steps=null
                        # DDIM-10 is the default because the grid's 15 cells cannot afford DDPM-100's 10x
                        # acting time here (docs/results/studies/tuning.md "Diffusion Policy (Lift)")
