"""Train RCP by behaviour cloning on scripted robosuite demos and evaluate it.

    python recipes/bc_rcp.py env=Lift                    # state obs, small preset, CPU defaults
    python recipes/bc_rcp.py env=Stack model=base train.steps=20000
    python recipes/bc_rcp.py env=Lift obs=rgb resume=outputs/<run>/checkpoint.pt

Outputs land in hydra's run directory: checkpoint.pt, metrics.csv, training_curve.png, results.json.
"""

import hydra
from omegaconf import DictConfig


@hydra.main(config_path="config", config_name="bc_rcp", version_base=None)
def main(cfg: DictConfig) -> None:
    from rcp_modules.data.validate import check_demo_file

    check_demo_file(cfg.data.path)  # a bad file is refused in seconds, before torch loads
    from rcp_modules.train.threads import configure_threads

    print(configure_threads(cfg.train.get("threads")), flush=True)  # before torch loads
    from rcp_modules.train.recipe import hydra_main

    hydra_main(cfg)


if __name__ == "__main__":
    main()
