policy: act           # TorchRL's ACTModel + ACTLoss (the baseline of recipes/bc_act.py)
preset: small         # small: RCP small's width (128, 4 heads), 4 encoder / 7 decoder layers
                      # paper: hidden 512, 8 heads, FFN 3200 (ACT paper, 55 M parameters)
horizon: null         # actions per chunk (ACTConfig.chunk_size); null: the preset's
overrides: {}         # any ACTConfig field, e.g. +model.overrides.kl_weight=1.0;
                      # +model.overrides.mask_padding=false: TorchRL's ACTLoss as it is (padded steps in L1)
