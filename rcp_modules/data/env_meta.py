"""What a robomimic file says about its env, and the one map between file and env names.

robomimic describes the env of a file in ``data.attrs["env_args"]``: ``{"env_name", "type"
(1: robosuite), "env_kwargs"}``, where ``env_kwargs`` are exactly ``robosuite.make``'s keyword
arguments (robots, controller config, control frequency, cameras, ...), so that its tools can
rebuild the env with ``robosuite.make(env_name, **env_kwargs)``. robomimic names robosuite's
``object-state`` observation ``object``. Files written here add the project's own metadata (the
collect config, the action-space name, the anchor's definition) as JSON in ``data.attrs["rcp"]``.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from rcp_modules.envs.robosuite_env import default_horizon, robosuite_kwargs, robot_count

__all__ = [
    "ANCHORS",
    "CONTROLLERS",
    "ENV_SETS",
    "FORMAT_VERSION",
    "RCP_ATTR",
    "ROBOSUITE",
    "DatasetEnv",
    "anchor_definition",
    "controller_action_space",
    "dataset_env",
    "make_env_args",
    "per_robot",
    "robot_names",
]

ROBOSUITE = 1
"""robomimic's ``EnvType.ROBOSUITE_TYPE``, the ``type`` of ``env_args``."""
RCP_ATTR = "rcp"
"""``data.attrs`` key of the project's metadata (JSON)."""
FORMAT_VERSION = 2
"""2: robomimic names and ``env_args``; 1 (no ``rcp`` attribute): robosuite's names and the
project's own ``env_kwargs`` (``action_space``, ``cameras``, ``image_size``, ...)."""

ANCHORS = {
    "joint_position": "the 7 measured joint positions + the gripper state (sign of the last "
    "gripper command, -1 before the first step)",
    "osc_delta": "6 zeros (the current pose is the zero delta) + the gripper state (sign of the "
    "last gripper command, -1 before the first step)",
}
"""The anchor of one robot, per action space."""


def anchor_definition(action_space_name: str, robots: int = 1) -> str:
    """How the anchor of ``robots`` robots is defined (a file's ``rcp`` metadata)."""
    one = ANCHORS[action_space_name]
    return one if robots == 1 else f"per robot, robot0 first, as in the actions: {one}"


CONTROLLERS = {("OSC_POSE", "delta"): "osc_delta", ("JOINT_POSITION", "absolute"): "joint_position"}
"""(controller type, input type) -> the action space it gives its actions."""

ENV_SETS = frozenset(
    {
        "robots",
        "controller_configs",
        "has_renderer",
        "has_offscreen_renderer",
        "use_camera_obs",
        "camera_names",
        "camera_heights",
        "camera_widths",
        "horizon",
        "control_freq",
        "hard_reset",
        "seed",
        "render_gpu_device_id",
    }
)
"""``robosuite.make`` arguments that :class:`RobosuiteEnv` sets from its own arguments."""


def robot_names(env_kwargs: Mapping[str, Any]) -> list[str]:
    """The ``robots`` of ``robosuite.make``'s arguments, as a list (robosuite takes a string too)."""
    robots = env_kwargs.get("robots", ["Panda"])
    return [robots] if isinstance(robots, str) else list(robots)


def per_robot(names: Sequence[str], robots: int) -> list[str]:
    """Observation names for ``robots`` robots: each ``robot0_`` name once per robot, robot by
    robot (``robot0_eef_pos, robot1_eef_pos``), other robots' names dropped, the rest kept after.
    """
    prefix = re.compile(r"robot\d+_")
    own = [n.removeprefix("robot0_") for n in names if n.startswith("robot0_")]
    shared = [n for n in names if not prefix.match(n)]
    return [f"robot{i}_{n}" for i in range(robots) for n in own] + shared


@dataclass
class DatasetEnv:
    """The env a file's demos were recorded in, as :class:`~rcp_modules.envs.RobosuiteEnv` arguments."""

    task: str
    robot: str
    action_space: str
    control_freq: int = 20
    horizon: int | None = None
    cameras: list[str] = field(default_factory=list)
    image_size: int = 84
    controller_configs: dict | None = None  # None: the action space's own (format 1 files)
    robosuite_kwargs: dict[str, Any] = field(default_factory=dict)  # the file's other arguments

    def env_kwargs(self) -> dict[str, Any]:
        """``RobosuiteEnv(**env_kwargs())`` rebuilds the env (cameras as the file recorded them)."""
        options = dict(self.robosuite_kwargs)
        if self.controller_configs is not None:
            options["controller_configs"] = self.controller_configs
        return {
            "task": self.task,
            "robot": self.robot,
            "action_space": self.action_space,
            "cameras": list(self.cameras),
            "image_size": self.image_size,
            "horizon": self.horizon or default_horizon(self.task),
            "control_freq": self.control_freq,
            **options,
        }


def make_env_args(
    task: str,
    robot: str,
    action_space_name: str,
    cameras: Sequence[str] = (),
    image_size: int = 84,
    horizon: int | None = None,
    control_freq: int = 20,
) -> dict[str, Any]:
    """robomimic's ``env_args`` of an env configured as :class:`RobosuiteEnv` configures it."""
    kwargs = robosuite_kwargs(
        robot,
        action_space_name,
        cameras,
        image_size,
        horizon or default_horizon(task),
        control_freq,
        robots=robot_count(task),
    )
    return {"env_name": task, "type": ROBOSUITE, "env_kwargs": kwargs}


def controller_action_space(controller_configs: Mapping[str, Any]) -> str:
    """The action space of a robosuite controller config (>= 1.5 composite, or <= 1.4 part)."""
    part = controller_configs
    if "body_parts" in part:
        arms = [name for name in ("right", "left") if name in part["body_parts"]]
        if not arms:
            raise ValueError(
                f"controller_configs has no arm controller (body_parts: {sorted(part['body_parts'])})"
            )
        part = part["body_parts"][arms[0]]
    kind = part.get("type")
    inputs = part.get("input_type", "delta" if part.get("control_delta", True) else "absolute")
    if (kind, inputs) not in CONTROLLERS:
        known = ", ".join(f"{t} with {i} input -> {s}" for (t, i), s in CONTROLLERS.items())
        raise ValueError(
            f"controller {kind} with {inputs} input has no action space here ({known})"
        )
    return CONTROLLERS[kind, inputs]


def dataset_env(env_args: Mapping[str, Any]) -> DatasetEnv:
    """The env described by a file's ``env_args``; ``ValueError`` names what does not fit."""
    missing = [key for key in ("env_name", "env_kwargs") if key not in env_args]
    if missing:
        raise ValueError(f"env_args lacks {missing}; it has {sorted(env_args)}")
    if env_args.get("type", ROBOSUITE) != ROBOSUITE:
        raise ValueError(f"env_args type {env_args['type']} is not robosuite ({ROBOSUITE})")
    task, kwargs = env_args["env_name"], dict(env_args["env_kwargs"])
    robots = robot_names(kwargs)
    if len(robots) != robot_count(task) or len(set(robots)) != 1:
        raise ValueError(
            f"env_kwargs robots {robots}: one robot is supported for {task} (two-arm tasks: "
            "two of one model)"
        )
    if "action_space" in kwargs:  # format 1: the project's own env arguments
        return DatasetEnv(
            task=task,
            robot=robots[0],
            action_space=kwargs["action_space"],
            control_freq=int(kwargs.get("control_freq", 20)),
            horizon=kwargs.get("horizon"),
            cameras=list(kwargs.get("cameras", [])),
            image_size=int(kwargs.get("image_size", 84)),
        )
    if "controller_configs" not in kwargs:
        raise ValueError(
            "env_kwargs has no controller_configs: the file does not say what its actions mean"
        )
    controller = kwargs["controller_configs"]
    action_space = controller_action_space(controller)
    cameras = kwargs.get("camera_names", []) if kwargs.get("use_camera_obs") else []
    height = kwargs.get("camera_heights", 84)
    return DatasetEnv(
        task=task,
        robot=robots[0],
        action_space=action_space,
        control_freq=int(kwargs.get("control_freq", 20)),
        horizon=kwargs.get("horizon"),
        cameras=[cameras] if isinstance(cameras, str) else list(cameras),
        image_size=int(height[0] if isinstance(height, list) else height),
        controller_configs=controller,
        robosuite_kwargs={k: v for k, v in kwargs.items() if k not in ENV_SETS},
    )
