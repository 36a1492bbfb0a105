"""Train RCP by behaviour cloning on scripted robosuite demos and evaluate it.

    python recipes/bc_rcp.py env=Lift                    # state obs, small preset, CPU defaults
    python recipes/bc_rcp.py env=Stack model=base train.steps=20000
    python recipes/bc_rcp.py env=Lift obs=rgb resume=outputs/<run>/checkpoint.pt

Outputs land in hydra's run directory: checkpoint.pt, metrics.csv, training_curve.png, results.json.
"""

from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig


@hydra.main(config_path="config", config_name="bc_rcp", version_base=None)
def main(cfg: DictConfig) -> None:
    from rcp_modules.recipe import run, summary

    out_dir = Path(HydraConfig.get().runtime.output_dir)
    results = run(cfg, out_dir)
    print(summary(results))
    print(f"outputs: {out_dir}")


if __name__ == "__main__":
    main()
