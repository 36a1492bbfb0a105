backend: wandb        # TorchRL WandbLogger; offline by default: no account or network needed
project: rcp
mode: offline         # "online" to sync (needs `wandb login`)
