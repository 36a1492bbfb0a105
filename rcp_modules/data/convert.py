"""Convert a robomimic HDF5 demo file to another dataset format.

    python -m rcp_modules.data.convert IN.hdf5 OUT_DIR format=lerobot [repo_id=local/NAME]

``format=lerobot`` writes a LeRobot dataset (v3.0) with LeRobot's own class
(:func:`~rcp_modules.data.lerobot.write_lerobot`); LeRobot's ``LeRobotDataset("local/NAME",
root=OUT_DIR)`` loads it.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from rcp_modules.data.lerobot import write_lerobot

__all__ = ["FORMATS", "main"]

FORMATS = ("lerobot",)
"""The formats ``format=`` takes."""


def main(argv: Sequence[str] | None = None) -> None:
    """``IN OUT_DIR format=<name> [repo_id=<id>]``."""
    args = list(sys.argv[1:] if argv is None else argv)
    options = dict(a.split("=", 1) for a in args if "=" in a)
    paths = [a for a in args if "=" not in a]
    unknown = sorted(set(options) - {"format", "repo_id"})
    if len(paths) != 2 or unknown:
        raise SystemExit(
            f"usage: python -m rcp_modules.data.convert IN.hdf5 OUT_DIR format=lerobot [repo_id=ID]; got {args}"
        )
    if options.get("format") not in FORMATS:
        raise SystemExit(f"format={options.get('format')!r}: expected one of {list(FORMATS)}")
    out = write_lerobot(paths[0], paths[1], options.get("repo_id"))
    print(f"wrote a LeRobot dataset to {out}")


if __name__ == "__main__":
    main()
