"""Where each demo's gripper closes, relative to an object: at the first step of each gripper's
close command, the given ``*_to_*`` observation's distance in the plane and its height.

    python scripts/grasp_offsets.py outputs/demos/TwoArmHandover_Panda_100_state_h600_valid0.1_seed0.hdf5 \
        --keys gripper0_to_handle gripper1_to_handle --gripper-dims 7 15

Prints, per key, the mean and standard deviation over the file's demos: whether the demos
close at one place relative to the object (a target the observation gives) or at many.
"""

from __future__ import annotations

import argparse

import h5py
import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("file")
    parser.add_argument("--keys", nargs="+", required=True, help="obs keys, one per gripper")
    parser.add_argument("--gripper-dims", nargs="+", type=int, required=True, help="action dims")
    args = parser.parse_args()
    if len(args.keys) != len(args.gripper_dims):
        parser.error("--keys and --gripper-dims need one entry per gripper")
    with h5py.File(args.file, "r") as f:
        for key, dim in zip(args.keys, args.gripper_dims, strict=True):
            offsets = []
            for demo in f["data"].values():
                closing = int(np.argmax(demo["actions"][:, dim] > 0))  # first close command
                offsets.append(demo["obs"][key][closing])
            offsets = np.array(offsets)  # [demos, 3]
            planar, height = np.linalg.norm(offsets[:, :2], axis=1), offsets[:, 2]
            print(
                f"{key} at the close ({len(offsets)} demos): in the plane "
                f"{planar.mean() * 100:.2f} +- {planar.std() * 100:.2f} cm, "
                f"height {height.mean() * 100:+.2f} +- {height.std() * 100:.2f} cm"
            )


if __name__ == "__main__":
    main()
