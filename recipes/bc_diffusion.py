"""Train Diffusion Policy (Chi et al.'s ConditionalUnet1D, DDPM) exactly as bc_rcp.py trains RCP.

Same demos, replay buffer, steps, evaluation seeds and results.json; the model group is
recipes/config/model/dp.yaml, the optimiser and execution Chi et al.'s (bc_diffusion.yaml).
State observations only, the last 2 steps of each.

    python recipes/bc_diffusion.py env=Lift                          # DP small, DDPM 100 steps
    python recipes/bc_diffusion.py env=Lift +model.overrides.sampler=ddim +model.overrides.inference_steps=10
"""

import hydra
from omegaconf import DictConfig


@hydra.main(config_path="config", config_name="bc_diffusion", version_base=None)
def main(cfg: DictConfig) -> None:
    from rcp_modules.data.validate import check_demo_file

    check_demo_file(cfg.data.path)  # a bad file is refused in seconds, before torch loads
    from rcp_modules.train.threads import configure_threads

    print(configure_threads(cfg.train.get("threads")), flush=True)  # before torch loads
    from rcp_modules.train.recipe import hydra_main

    hydra_main(cfg)


if __name__ == "__main__":
    main()
