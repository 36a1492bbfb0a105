#!/usr/bin/env bash
# LeRobot's dataset class beside our torch: lerobot 0.4.4 pins torch < 2.11, so pip's resolver will
# not install it here; without its dependencies, then with the ones its dataset code imports
# (../shared/DESIGN.md: pyarrow 19, since pyarrow 26 needs numpy 2 and ours stays < 2), it reads
# and writes LeRobot v3.0 datasets. pip warns that lerobot's pins are not met: that is expected.
set -euo pipefail
pip install --no-deps "lerobot==0.4.4"
pip install "datasets<4.2" "huggingface_hub<0.36" "pandas==2.2.3" pytz "pyarrow==19.0.1" \
  accelerate safetensors av jsonlines deepdiff "draccus==0.10.0" einops "numpy<2"
