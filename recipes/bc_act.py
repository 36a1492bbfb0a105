"""Train the ACT baseline (TorchRL's ACTModel + ACTLoss) exactly as bc_rcp.py trains RCP.

Same demos, replay buffer, optimiser schedule, steps, evaluation seeds and results.json; only
the model group differs (recipes/config/model/act.yaml). State observations only.

    python recipes/bc_act.py env=Lift                    # ACT small: width 128, 4 heads
    python recipes/bc_act.py env=Stack model.preset=paper # the ACT paper's size (55 M parameters)
"""

import hydra
from omegaconf import DictConfig


@hydra.main(config_path="config", config_name="bc_act", version_base=None)
def main(cfg: DictConfig) -> None:
    from rcp_modules.data.validate import check_demo_file

    check_demo_file(cfg.data.path)  # a bad file is refused in seconds, before torch loads
    from rcp_modules.train.threads import configure_threads

    print(configure_threads(cfg.train.get("threads")), flush=True)  # before torch loads
    from rcp_modules.train.recipe import hydra_main

    hydra_main(cfg)


if __name__ == "__main__":
    main()
