policy: dp            # Diffusion Policy (Chi et al.): recipes/bc_diffusion.py
preset: small         # small: U-Net widths (64, 128, 256), for the grid on a CPU
                      # paper: Chi et al.'s state U-Net, widths (256, 512, 1024)
horizon: null         # actions per denoised chunk (DiffusionConfig.horizon, from the older observed step); null: 16
overrides: {}         # any DiffusionConfig field, e.g. +model.overrides.sampler=ddim +model.overrides.inference_steps=10
