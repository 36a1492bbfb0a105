"""Render camera observations into a robomimic HDF5 file from each demo's MuJoCo states.

    python -m rcp_modules.data.render IN.hdf5 OUT.hdf5 [cameras=[agentview,robot0_eye_in_hand]]
        [size=84] [workers=1] [progress=true] [atol=0.005] [check_keys=null] [fast_render=false]

robomimic's v1.5 datasets ship low-dim observations only; as its
``scripts/dataset_states_to_obs.py`` does, this rebuilds the env from IN's ``env_args``, resets it
to each demo's ``model_file``, sets each of the demo's ``states`` and renders the cameras.

OUT holds IN's demos under their names and in their order, with IN's stored observations plus
``obs/<camera>_image`` (uint8 ``[T, H, W, 3]`` on disk, upright). Where IN has ``next_obs``, OUT
has IN's plus ``next_obs/<camera>_image``: the images of step ``t + 1``, the last one rendered
after executing the last action from the last state, as robomimic does (an approximation where
the robot touches something: MuJoCo's solver warm start is not part of a state). Actions,
rewards, dones, states, model files, demo attributes and masks are copied as they are;
``env_args`` are IN's with the cameras turned on; the project's metadata gets a ``render`` entry
and ``fast_render`` (``fast_render=true`` renders without reflections, as
``obs=rgb``'s own demos are: a run on OUT then evaluates with the same rendering).

Every state is checked against the stored observations named by ``check_keys`` before its images
are kept: a ``model_file`` or ``states`` that does not reproduce the recorded scene is an error
naming the demo, key and step, not a file of images of another scene. OUT appears only when every
demo rendered.
"""

from __future__ import annotations

import multiprocessing as mp
import sys
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf
from tqdm import tqdm

from rcp_modules.data.demo_render import ATOL, model_cameras, read_demo, render_demo
from rcp_modules.data.env_meta import dataset_env, make_env_args
from rcp_modules.data.errors import DatasetError
from rcp_modules.data.robomimic import (
    Episode,
    RobomimicWriter,
    demo_names,
    read_dataset_env,
    read_env_args,
    read_masks,
    read_meta,
)
from rcp_modules.envs import RobosuiteEnv

__all__ = [
    "CAMERAS",
    "USAGE",
    "RenderConfig",
    "main",
    "parse_config",
    "render",
    "rendered_env_args",
]

CAMERAS = ("agentview", "robot0_eye_in_hand")
"""robomimic's image datasets' cameras."""
USAGE = (
    "usage: python -m rcp_modules.data.render IN.hdf5 OUT.hdf5 "
    "[cameras=[agentview,robot0_eye_in_hand]] [size=84] [workers=1] [progress=true] "
    "[fast_render=false]"
)


@dataclass
class RenderConfig:
    source: str
    out: str
    cameras: list[str] = field(default_factory=lambda: list(CAMERAS))
    size: int = 84
    workers: int = 1
    progress: bool = True
    check_keys: list[str] | None = None  # None: default_check_keys; []: no check
    atol: float = ATOL
    fast_render: bool = False  # no reflections (simplify_rendering): about 2x cheaper env steps

    def __post_init__(self) -> None:
        source, out = Path(self.source), Path(self.out)
        if not source.is_file():
            raise FileNotFoundError(f"{source}: no such file (the robomimic file to render)")
        if out.resolve() == source.resolve() or (out.exists() and out.samefile(source)):
            raise ValueError(f"OUT {out} is IN: write the rendered demos to another file")
        if not self.cameras:
            raise ValueError(
                "cameras is empty: name the cameras to render, e.g. cameras=[agentview]"
            )
        if len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"cameras {list(self.cameras)} names a camera twice")
        if self.size < 1:
            raise ValueError(f"size must be >= 1, got {self.size}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if not self.atol > 0:
            raise ValueError(f"atol must be > 0, got {self.atol}")


def rendered_env_args(env_args: Mapping[str, Any], cameras: Sequence[str], size: int) -> dict:
    """``env_args`` with ``cameras`` rendered at ``size`` x ``size``, as robomimic writes them."""
    kwargs = dict(env_args["env_kwargs"])
    if "action_space" in kwargs:  # format 1: the project's own arguments; write robosuite's
        env = dataset_env(env_args)
        return make_env_args(
            env.task, env.robot, env.action_space, cameras, size, env.horizon, env.control_freq
        )
    kwargs.update(
        camera_names=list(cameras),
        camera_heights=size,
        camera_widths=size,
        use_camera_obs=True,
        has_offscreen_renderer=True,
    )
    return {**env_args, "env_kwargs": kwargs}


_WORKER_ENV: dict[str, RobosuiteEnv] = {}
"""The env of a worker process, built on its first demo."""


def _render_in_worker(
    env_kwargs: dict, path: str, check_keys: Sequence[str] | None, atol: float, name: str
) -> Episode:
    if "env" not in _WORKER_ENV:
        _WORKER_ENV["env"] = RobosuiteEnv(**env_kwargs)
    return render_demo(_WORKER_ENV["env"], path, name, check_keys, atol)


def _rendered(config: RenderConfig, env_kwargs: dict, names: Sequence[str]) -> Iterator[Episode]:
    """The rendered demos in the order of ``names``, from one process or a pool of workers."""
    if config.workers == 1:
        env = RobosuiteEnv(**env_kwargs)
        try:
            for name in names:
                yield render_demo(env, config.source, name, config.check_keys, config.atol)
        finally:
            env.close()
        return
    task = partial(_render_in_worker, env_kwargs, config.source, config.check_keys, config.atol)
    pool = ProcessPoolExecutor(min(config.workers, len(names)), mp_context=mp.get_context("spawn"))
    try:
        yield from pool.map(task, names)
    finally:
        pool.shutdown(cancel_futures=True)


def render(config: RenderConfig) -> Path:
    """Render ``config.cameras`` into every demo of ``config.source``; write ``config.out``."""
    source, out = Path(config.source), Path(config.out)
    env = read_dataset_env(source)
    if env is None:
        raise DatasetError(
            f"{source}: no env_args: the file does not say which env its demos ran in, "
            "so their scenes cannot be rebuilt"
        )
    names = demo_names(source)
    if not names:
        raise DatasetError(f"{source}: no demos to render")
    known = model_cameras(read_demo(source, names[0]).model_file)
    unknown = [c for c in config.cameras if c not in known]
    if unknown:
        raise ValueError(f"unknown camera {unknown}; the model of {source} has cameras {known}")
    env_kwargs = {
        **env.env_kwargs(),
        "cameras": list(config.cameras),
        "image_size": config.size,
        "fast_render": config.fast_render,
    }
    meta = {k: v for k, v in read_meta(source).items() if k != "format_version"}
    meta["render"] = {
        "cameras": list(config.cameras),
        "size": config.size,
        "source": str(source.resolve()),
    }
    meta["fast_render"] = config.fast_render
    env_args = rendered_env_args(read_env_args(source), config.cameras, config.size)
    bar = tqdm(
        total=len(names), desc=f"render {source.name}", unit="demo", disable=not config.progress
    )
    episodes = _rendered(config, env_kwargs, names)
    try:
        with RobomimicWriter(out, env_args, meta=meta, masks=read_masks(source)) as writer:
            for episode in episodes:
                writer.add(episode, episode.name)
                bar.update(1)
    finally:
        episodes.close()
        bar.close()
    return out


def parse_config(argv: Sequence[str]) -> RenderConfig:
    """``IN OUT key=value ...``: the two paths, then options over :class:`RenderConfig`'s defaults."""
    paths = [a for a in argv if "=" not in a]
    options = [a for a in argv if "=" in a]
    if len(paths) != 2:
        raise ValueError(f"expected IN and OUT, got {paths}\n{USAGE}")
    merged = OmegaConf.merge(
        OmegaConf.structured(RenderConfig),
        {"source": paths[0], "out": paths[1]},
        OmegaConf.from_dotlist(options),
    )
    return RenderConfig(**OmegaConf.to_container(merged))


def main(argv: Sequence[str] | None = None) -> None:
    config = parse_config(sys.argv[1:] if argv is None else argv)
    path = render(config)
    print(
        f"rendered {', '.join(config.cameras)} at {config.size}x{config.size} "
        f"into {len(demo_names(path))} demos: {path}"
    )


if __name__ == "__main__":
    main()
