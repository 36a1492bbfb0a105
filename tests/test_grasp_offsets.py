"""scripts/grasp_offsets.py: where each demo's gripper closes relative to an object."""

import runpy
import sys
from pathlib import Path

import h5py
import numpy as np

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "grasp_offsets.py"


def test_it_reads_the_offset_at_each_demos_first_close(tmp_path, monkeypatch, capsys):
    path = tmp_path / "demos.hdf5"
    with h5py.File(path, "w") as f:
        for i, close_at in enumerate((2, 4)):
            actions = -np.ones((6, 2))
            actions[close_at:, 1] = 1.0
            offsets = np.zeros((6, 3))
            offsets[close_at] = (0.03, 0.04, -0.02)  # 5 cm in the plane at the close only
            f.create_dataset(f"data/demo_{i}/actions", data=actions)
            f.create_dataset(f"data/demo_{i}/obs/to_object", data=offsets)
    argv = [str(SCRIPT), str(path), "--keys", "to_object", "--gripper-dims", "1"]
    monkeypatch.setattr(sys, "argv", argv)
    runpy.run_path(str(SCRIPT), run_name="__main__")
    assert capsys.readouterr().out.strip() == (
        "to_object at the close (2 demos): in the plane 5.00 +- 0.00 cm, height -2.00 +- 0.00 cm"
    )
