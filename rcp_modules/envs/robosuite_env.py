"""robosuite tasks as a TorchRL :class:`~torchrl.envs.EnvBase`.

Observations follow the data contract of DESIGN.md: every low-dimensional entry robosuite
returns, by its robosuite name, under ``"observation"``; camera images as upright uint8
``[3, H, W]`` under ``("observation", "<camera>_image")``; the anchor (the robot state in the
action space) under ``("observation", "anchor")``. Each step also writes ``"success"``.
Episodes are truncated at ``horizon`` and, with ``terminate_on_success``, terminated on success.
Two-arm tasks (``TwoArmLift``, ``TwoArmHandover``) get two robots of the same model, placed as
:data:`TWO_ARM_CONFIGURATION` says.
"""

from __future__ import annotations

import copy
import logging
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np
import robosuite
import torch
from robosuite.controllers.composite.composite_controller_factory import (
    is_part_controller_config,
    refactor_composite_controller_config,
)
from robosuite.environments.base import REGISTERED_ENVS
from robosuite.environments.manipulation.two_arm_env import TwoArmEnv
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from rcp_modules.envs.action_spaces import GRIPPER_OPEN, action_space, gripper_state
from rcp_modules.envs.staged_rewards import STAGED_REWARDS
from rcp_modules.keys import ACTION, ANCHOR, IMAGE_SUFFIX, OBSERVATION, SUCCESS

__all__ = [
    "MODEL_SEED",
    "TASK_HORIZONS",
    "TWO_ARM_CONFIGURATION",
    "UNSTABLE",
    "RobosuiteEnv",
    "default_horizon",
    "gripper_indices",
    "make_render_current",
    "make_robosuite",
    "robosuite_kwargs",
    "robot_count",
    "simplify_rendering",
    "upright",
]

logger = logging.getLogger(__name__)
UNSTABLE = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
)
"""MuJoCo's warnings for NaN/Inf/huge state; it then resets the simulation state by itself."""

TASK_HORIZONS = {
    "Lift": 300,
    "Stack": 400,
    "PickPlaceCan": 500,
    "NutAssemblySquare": 500,
    "TwoArmLift": 300,
    "TwoArmHandover": 600,
    "TwoArmTransport": 1000,
}
TWO_ARM_CONFIGURATION = "opposed"
"""robosuite's ``env_configuration`` of the two-arm tasks: the robots face each other across the
table, robosuite's default for two robots (docs/data.md, "Two arms", says why)."""


def default_horizon(task: str) -> int:
    """Steps before truncation: generous multiples of the scripted experts' episode lengths."""
    return TASK_HORIZONS.get(task, 500)


def robot_count(task: str) -> int:
    """The robots a robosuite task takes: 2 for the two-arm tasks (``TwoArmLift``), else 1."""
    env_class = REGISTERED_ENVS.get(task)
    return 2 if env_class is not None and issubclass(env_class, TwoArmEnv) else 1


def gripper_indices(env) -> list[int]:
    """Where each robot's gripper command sits in a robosuite env's action: robosuite
    concatenates the robots' actions in robot order, each arm first, then its gripper."""
    return [int(end) - 1 for end in np.cumsum([robot.action_dim for robot in env.robots])]


def robosuite_kwargs(
    robot: str = "Panda",
    action_space_name: str = "joint_position",
    cameras: Sequence[str] = (),
    image_size: int = 84,
    horizon: int = 400,
    control_freq: int = 20,
    controller_configs: dict | None = None,
    robots: int = 1,
    **kwargs,
) -> dict[str, Any]:
    """``robosuite.make``'s keyword arguments for ``robots`` robots, action space and cameras.

    ``controller_configs`` (e.g. a dataset's, robosuite <= 1.4 part configs included) replaces
    the action space's own controller, for every robot. Two robots are placed as
    :data:`TWO_ARM_CONFIGURATION` (``env_configuration`` in ``kwargs`` overrides it). What
    robomimic files store as ``env_kwargs``.
    """
    if robot not in robosuite.ALL_ROBOTS:
        raise ValueError(f"unknown robot {robot!r}; valid robots: {sorted(robosuite.ALL_ROBOTS)}")
    if controller_configs is None:
        controller_configs = action_space(action_space_name).controller_config(robot)
    elif is_part_controller_config(controller_configs):  # robosuite <= 1.4 (robomimic v1.5 files)
        controller_configs = refactor_composite_controller_config(
            copy.deepcopy(controller_configs), robot, ["right"]
        )
    cameras = list(cameras)
    placement = {"env_configuration": TWO_ARM_CONFIGURATION} if robots == 2 else {}
    return {
        "robots": [robot] * robots,
        **placement,
        "controller_configs": controller_configs,
        "has_renderer": False,
        "has_offscreen_renderer": bool(cameras),
        "use_camera_obs": bool(cameras),
        "camera_names": cameras or ["agentview"],
        "camera_heights": image_size,
        "camera_widths": image_size,
        "horizon": horizon,
        "control_freq": control_freq,
        "hard_reset": False,
        **kwargs,
    }


MODEL_SEED = 0
"""Seeds the draws robosuite makes while it builds a task's scene (Lift's cube size): every env,
in every process, builds the same scene, so that an episode depends on its reset seed alone."""


def make_robosuite(task: str, seed: int | None = None, **kwargs):
    """A raw robosuite env: ``robosuite.make(task, **robosuite_kwargs(**kwargs))`` with the
    task's number of robots."""
    if task not in robosuite.ALL_ENVIRONMENTS:
        raise ValueError(
            f"unknown robosuite task {task!r}; valid tasks: {sorted(robosuite.ALL_ENVIRONMENTS)}"
        )
    return robosuite.make(task, seed=seed, **robosuite_kwargs(robots=robot_count(task), **kwargs))


def simplify_rendering(env) -> None:
    """Cheaper offscreen images for a raw robosuite env: the scene without reflections.

    On a CPU (Mesa's llvmpipe) the table's mirror image of the robot is more than half of an
    image's cost: without it an env step with two 84x84 cameras is about 2x cheaper
    (``benchmarks/render_cost.py``). The
    images differ (a table without the reflection), so demos and evaluation must render alike:
    :class:`RobosuiteEnv` ``fast_render`` and the files' metadata carry it.
    """
    context = env.sim._render_context_offscreen
    if context is not None:
        context.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0


def make_render_current(env) -> None:
    """Make a raw robosuite env's offscreen GL context the current one, before it renders.

    robosuite renders into whichever context is current and makes its own current only when it
    builds it; freeing another env's context (``eglReleaseThread`` when it is closed or
    collected) unbinds it, after which images come back with a stale border row that varies
    from render to render (seen here in llvmpipe). A render context collected after another
    env was built also deletes that env's GL objects: keep no reference to an env's render
    context past :meth:`RobosuiteEnv.close`.
    """
    context = env.sim._render_context_offscreen
    if context is not None:
        context.gl_ctx.make_current()


def upright(image: np.ndarray) -> np.ndarray:
    """robosuite renders ``[H, W, 3]`` upside down: flip it and move channels first, ``[3, H, W]``."""
    return np.ascontiguousarray(image[::-1].transpose(2, 0, 1))


class RobosuiteEnv(EnvBase):
    """A robosuite task, robot and action space by name, with TorchRL specs.

    Args:
        task: robosuite environment name, e.g. ``"Lift"``, ``"Stack"``, ``"TwoArmLift"``.
        robot: robosuite robot name (``"Panda"``); two-arm tasks get two of it.
        action_space: ``"joint_position"`` (absolute joint targets + gripper, the default) or
            ``"osc_delta"`` (robosuite's OSC_POSE deltas + gripper), per robot: two robots
            act with ``[arm0, gripper0, arm1, gripper1]``.
        cameras: camera names to render, e.g. ``["agentview"]``; none by default.
        image_size: square camera resolution.
        horizon: steps before truncation (default: :data:`TASK_HORIZONS`, else 500).
        seed: seed of the first reset (``None``: drawn from entropy); :meth:`set_seed` reseeds
            the next reset. The scene itself is built from :data:`MODEL_SEED`.
        terminate_on_success: end the episode (``terminated``) at the first success.
        fast_render: render the cameras without reflections (:func:`simplify_rendering`,
            about 2x cheaper on a CPU; slightly other images).
        **kwargs: passed to ``robosuite.make`` (e.g. ``reward_shaping=True``: for a task with
            none in robosuite, ours from :data:`~rcp_modules.envs.staged_rewards.STAGED_REWARDS`; or a dataset's
            ``controller_configs``, which then give ``action_space``'s actions their meaning).
    """

    def __init__(
        self,
        task: str = "Lift",
        robot: str = "Panda",
        action_space: str = "joint_position",
        cameras: Sequence[str] = (),
        image_size: int = 84,
        horizon: int | None = None,
        control_freq: int = 20,
        seed: int | None = None,
        terminate_on_success: bool = True,
        fast_render: bool = False,
        device: str | torch.device = "cpu",
        **kwargs,
    ) -> None:
        super().__init__(device=device, batch_size=torch.Size([]))
        horizon = default_horizon(task) if horizon is None else horizon
        self.task, self.robot, self.horizon = task, robot, horizon
        self.action_space_name = action_space
        self.cameras = list(cameras)
        self.image_size = image_size
        self.terminate_on_success = terminate_on_success
        self._space = globals()["action_space"](action_space)
        self._staged_reward = STAGED_REWARDS.get(task) if kwargs.get("reward_shaping") else None
        if self._staged_reward is not None:
            kwargs["reward_shaping"] = False  # robosuite has none for the task: ours instead
        self._env = make_robosuite(
            task,
            MODEL_SEED,
            robot=robot,
            action_space_name=action_space,
            cameras=cameras,
            image_size=image_size,
            horizon=horizon,
            control_freq=control_freq,
            **kwargs,
        )
        self.fast_render = fast_render
        if fast_render:
            simplify_rendering(self._env)
        self._set_seed(seed)
        sample = self._env.reset()  # robosuite has just made its render context current
        self._grippers = gripper_indices(self._env)
        self._gripper_commands = [GRIPPER_OPEN] * len(self._grippers)
        self._steps = 0
        self._make_specs(sample)

    @property
    def robosuite_env(self):
        """The wrapped robosuite env (for states, the model XML, rendering)."""
        return self._env

    def _make_specs(self, sample: dict[str, np.ndarray]) -> None:
        entries = {}
        for name, value in sample.items():
            if name.endswith(IMAGE_SUFFIX):
                if name[: -len(IMAGE_SUFFIX)] not in self.cameras:
                    continue
                h, w, _ = value.shape
                entries[name] = Bounded(
                    0, 255, shape=(3, h, w), dtype=torch.uint8, device=self.device
                )
            else:
                entries[name] = Unbounded(
                    shape=np.shape(value), dtype=torch.float32, device=self.device
                )
        anchor = self._space.anchors(sample, self._gripper_commands)
        entries[ANCHOR[1]] = Unbounded(shape=anchor.shape, dtype=torch.float32, device=self.device)
        self.observation_spec = Composite(
            {
                OBSERVATION: Composite(entries, device=self.device),
                SUCCESS: Categorical(2, shape=(1,), dtype=torch.bool),
            },
            device=self.device,
        )
        low, high = self._action_bounds()
        self.action_spec = Bounded(
            low, high, shape=low.shape, dtype=torch.float32, device=self.device
        )
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32, device=self.device)
        flag = Categorical(2, shape=(1,), dtype=torch.bool, device=self.device)
        self.full_done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), device=self.device
        )

    def _action_bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        low, high = (bound.copy() for bound in self._env.action_spec)
        if self.action_space_name == "joint_position":
            start = 0
            for robot in self._env.robots:
                joint_ids = [self._env.sim.model.joint_name2id(j) for j in robot.robot_joints]
                ranges = self._env.sim.model.jnt_range[joint_ids]  # [joints, 2]
                arm = slice(start, start + len(joint_ids))
                low[arm], high[arm] = ranges[:, 0], ranges[:, 1]
                start += robot.action_dim
        return torch.as_tensor(low, dtype=torch.float32), torch.as_tensor(high, dtype=torch.float32)

    def _observation(self, raw: dict[str, np.ndarray], success: bool) -> TensorDict:
        spec = self.observation_spec[OBSERVATION]
        obs = {}
        for name in spec.keys():
            if name == ANCHOR[1]:
                value = self._space.anchors(raw, self._gripper_commands)
            elif name.endswith(IMAGE_SUFFIX):
                value = upright(raw[name])
            else:
                value = np.asarray(raw[name], dtype=np.float32)
            obs[name] = torch.as_tensor(value, device=self.device)
        return TensorDict(
            {OBSERVATION: obs, SUCCESS: torch.tensor([success], device=self.device)},
            batch_size=[],
            device=self.device,
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        make_render_current(self._env)
        raw = self._env.reset()
        self._gripper_commands = [GRIPPER_OPEN] * len(self._grippers)
        self._steps = 0
        self._instabilities = self._instability_count()
        out = self._observation(raw, False)
        false = torch.zeros(1, dtype=torch.bool, device=self.device)
        out.update({"done": false, "terminated": false.clone(), "truncated": false.clone()})
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(ACTION).detach().cpu().numpy().astype(np.float64)
        make_render_current(self._env)
        raw, reward, _, _ = self._env.step(action)
        if self._staged_reward is not None:
            reward = self._staged_reward(self._env)
        self._gripper_commands = [
            gripper_state(action[i], previous)
            for i, previous in zip(self._grippers, self._gripper_commands, strict=True)
        ]
        self._steps += 1
        count = self._instability_count()
        unstable, self._instabilities = count > self._instabilities, count
        success = bool(self._env._check_success()) and not unstable
        terminated = (success and self.terminate_on_success) or unstable
        if unstable:
            logger.warning(
                "%s: the simulation became unstable at step %d (MuJoCo reset its state); "
                "the episode ends here as a failure",
                self.task,
                self._steps,
            )
        truncated = self._steps >= self.horizon
        out = self._observation(raw, success)
        out.update(
            {
                "reward": torch.tensor([reward], dtype=torch.float32, device=self.device),
                "done": torch.tensor([terminated or truncated], device=self.device),
                "terminated": torch.tensor([terminated], device=self.device),
                "truncated": torch.tensor([truncated], device=self.device),
            }
        )
        return out

    def _instability_count(self) -> int:
        warnings = self._env.sim.data.warning
        return sum(int(warnings[w].number) for w in UNSTABLE)

    def _set_seed(self, seed: int | None) -> None:
        # robosuite's placement samplers and robot-noise draws hold this Generator: reseed it in place.
        self._env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state

    def get_state(self) -> np.ndarray:
        """The flattened MuJoCo state (robomimic's ``states``)."""
        return np.asarray(self._env.sim.get_state().flatten())

    def close(self, *, raise_if_closed: bool = True) -> None:
        env = getattr(self, "_env", None)
        if env is not None:
            env.close()
            self._env = None
        super().close(raise_if_closed=raise_if_closed)
