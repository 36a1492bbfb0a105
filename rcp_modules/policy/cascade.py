"""The Recursive Cascade Policy and its TorchRL actor (paper Alg. 3: one generator call per level)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import Tensor, nn

from rcp_modules.keys import ACTION, ACTION_CHUNK, ANCHOR, key_name
from rcp_modules.policy.aggregator import LatentAggregator
from rcp_modules.policy.decoder import WaypointDecoder
from rcp_modules.policy.encoders import ObservationEncoder, WaypointEncoder
from rcp_modules.policy.generator import RecursiveGenerator
from rcp_modules.policy.layers import KeyValue
from rcp_modules.policy.normalize import Stats, ZScore, set_stats
from rcp_modules.policy.presets import RCPConfig
from rcp_modules.policy.tree import CascadeTree
from rcp_modules.policy.validation import check_batch, check_input, missing_keys_error

__all__ = ["CascadeActor", "ChunkActor", "RecursiveCascadePolicy", "residual_mask"]


def residual_mask(config: RCPConfig, action_dim: int) -> Tensor:
    """``[A]``: 1 in the dims ``start_residual`` offsets from a segment's start, else 0."""
    dims = config.residual_dims
    if dims is None:
        return torch.ones(action_dim)
    if max(dims) >= action_dim:
        raise ValueError(
            f"RCPConfig.residual_dims must index the {action_dim} action dims, got {list(dims)}"
        )
    mask = torch.zeros(action_dim)
    mask[list(dims)] = 1.0
    return mask


class RecursiveCascadePolicy(nn.Module):
    """Raw observations in, raw ``action_chunk`` ``[..., H, A]`` out (``H = config.horizon``).

    Holds the observation encoder ``E_phi``, waypoint encoder ``P_psi``, generator ``G_theta``,
    latent aggregator and waypoint decoder ``D_psi``, and the z-score statistics of every
    low-dimensional input and of the actions. The anchor (the robot state in action space) is
    z-scored with the action statistics when it starts the root segment; with
    ``config.proprio_token`` it is also an observation token of its own.

    ``forward`` takes tensors ordered as ``in_keys``; :class:`CascadeActor` wraps it for TensorDicts.

    ``parent_latents`` (an acting option, not part of the weights): ``True`` (paper Alg. 3) hands
    each level's aggregated latents to its children; ``False`` gives every level the null latent,
    the only one segment mode trains with, for a policy trained with ``segment_ratio=1.0``, whose
    aggregator never received a gradient.
    """

    parent_latents: bool = True

    def __init__(
        self,
        config: RCPConfig,
        action_dim: int,
        state_shapes: Mapping[NestedKey, int] | None = None,
        camera_shapes: Mapping[NestedKey, tuple[int, int]] | None = None,
        anchor_key: NestedKey = ANCHOR,
    ) -> None:
        super().__init__()
        state_shapes = dict(state_shapes or {})
        camera_shapes = dict(camera_shapes or {})
        if config.proprio_token:
            if state_shapes.get(anchor_key, action_dim) != action_dim:
                raise ValueError(
                    f"the anchor {key_name(anchor_key)} lives in the action space: expected "
                    f"{action_dim} dims, got {state_shapes[anchor_key]}"
                )
            state_shapes = {anchor_key: action_dim, **state_shapes}
        self.config = config
        self.tree = CascadeTree(config.k, config.depth, config.horizon)
        self.action_dim = action_dim
        self.anchor_key = anchor_key
        d = config.embed_dim
        self.observation_encoder = ObservationEncoder(
            state_shapes,
            camera_shapes,
            dim=d,
            num_heads=config.num_heads,
            num_layers=config.encoder_layers,
            ffn_dim=config.ffn_dim,
            dropout=config.dropout,
            frozen_batchnorm=config.frozen_batchnorm,
            group_norm=config.group_norm,
            image_crop=config.image_crop,
            camera_trunk=config.camera_trunk,
            camera_keypoints=config.camera_keypoints,
        )
        self.action_normalizer = ZScore(action_dim)
        self.waypoint_encoder = WaypointEncoder(action_dim, d)
        self.generator = RecursiveGenerator(
            config.k,
            config.depth,
            d,
            config.num_heads,
            config.num_blocks,
            config.ffn_dim,
            config.dropout,
        )
        self.aggregator = LatentAggregator(d, config.num_heads)
        self.decoder = WaypointDecoder(d, action_dim)
        self.register_buffer(
            "residual_mask", residual_mask(config, action_dim), persistent=False
        )  # [A]
        encoder_keys = self.observation_encoder.in_keys
        self._anchor_input = encoder_keys.index(anchor_key) if anchor_key in encoder_keys else None

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = self.observation_encoder.in_keys
        return keys if self._anchor_input is not None else [*keys, self.anchor_key]

    def input_shapes(self) -> dict[NestedKey, tuple[tuple[int, ...], torch.dtype]]:
        """Each input's trailing shape and dtype, in ``in_keys`` order: ``[F]`` float32 for
        low-dimensional entries and the anchor, ``[3, H, W]`` uint8 for camera images."""
        encoder = self.observation_encoder
        shapes = {}
        for key in self.in_keys:
            if key in encoder.camera_shapes:
                shapes[key] = ((3, *encoder.camera_shapes[key]), torch.uint8)
            else:
                shapes[key] = ((encoder.state_shapes.get(key, self.action_dim),), torch.float32)
        return shapes

    @property
    def horizon(self) -> int:
        """Actions per full-depth chunk, ``config.horizon`` (``k**depth`` unless set)."""
        return self.tree.horizon

    @property
    def normalizers(self) -> dict[NestedKey, ZScore]:
        """Every z-score module, by the key whose statistics it needs (``"action"`` for actions)."""
        return {ACTION: self.action_normalizer, **self.observation_encoder.normalizers}

    def set_stats(self, stats: Mapping[NestedKey, Stats]) -> None:
        """Load training-split statistics for ``"action"`` and every low-dimensional input."""
        set_stats(self.normalizers, stats)

    def backbone_parameters(self) -> list[nn.Parameter]:
        """The camera backbones' parameters (trained at ``train.backbone_lr`` when pretrained)."""
        return [p for cam in self.observation_encoder.cameras for p in cam.backbone.parameters()]

    def encode(self, *observations: Tensor) -> Tensor:
        """``M = E_phi(o)``: observation tokens ``[B, T, D]`` for inputs ordered as the encoder's keys."""
        return self.observation_encoder(*observations)

    def refine(
        self,
        memory_kv: Sequence[KeyValue],
        level: int | Tensor,
        starts: Tensor,
        ends: Tensor,
        end_is_open: Tensor,
        latents: Tensor | None,
        aggregate: bool = True,
    ) -> tuple[Tensor, Tensor | None]:
        """One batched generator call over the ``N`` segments of ``level``.

        Args:
            memory_kv: ``generator.project_memory`` of the observation tokens ``[B, T, D]``.
            starts, ends: ``[B, N, A]`` z-scored anchors.
            end_is_open: ``[N]`` bool.
            latents: ``[B, N, D]`` parent latents, or ``None`` (null token).
            aggregate: whether to compute the latents the children need (not at the last level).

        Returns:
            z-scored waypoints ``[B, N, k, A]`` and the aggregated latents ``[B, N, D]`` (or ``None``);
            with ``config.start_residual`` the decoder's outputs are offsets from ``starts`` (in
            ``config.residual_dims``, or every dim).
        """
        z = self.generator(
            memory_kv,
            level,
            self.waypoint_encoder(starts),
            self.waypoint_encoder(ends),
            end_is_open,
            latents,
        )  # [B, N, k, D]
        waypoints = self.decoder(z)  # [B, N, k, A]
        if self.config.start_residual:
            waypoints = waypoints + starts.unsqueeze(2) * self.residual_mask
        return waypoints, self.aggregator(z) if aggregate else None

    def unroll(self, memory: Tensor, anchor: Tensor, depth: int | None = None) -> list[Tensor]:
        """Run the cascade from the z-scored anchor ``[B, A]``; z-scored waypoints of every level.

        Level ``l`` gives ``[B, N, k, A]`` for its ``N = tree.num_segments(l)`` segments (``k**l``
        in a full tree), at the steps ``tree.output_indices(l)``; the children of a level start
        at its predictions. The observation keys/values are projected once and shared by every
        level.
        """
        depth = self._check_depth(depth)
        k = self.config.k
        memory_kv = self.generator.project_memory(memory)
        starts = ends = anchor.unsqueeze(1)  # [B, 1, A]
        end_is_open = self.tree.end_is_open(0).to(anchor.device)
        latents = None
        levels = []
        for level in range(depth):
            last = level == depth - 1
            aggregate = self.parent_latents and not last
            waypoints, aggregated = self.refine(
                memory_kv, level, starts, ends, end_is_open, latents, aggregate=aggregate
            )
            levels.append(waypoints)
            if not last:
                starts, ends, end_is_open = self.tree.children(level, waypoints, ends)
            if aggregate:
                latents = aggregated.repeat_interleave(k, dim=1)[:, : starts.shape[1]]  # [B, N', D]
        return levels

    def _check_depth(self, depth: int | None) -> int:
        if depth is None:
            return self.config.depth
        if not 1 <= depth <= self.config.depth:
            raise ValueError(
                f"depth must be in [1, {self.config.depth}] for a model trained with depth "
                f"{self.config.depth}, got {depth}"
            )
        return depth

    def prepare(self, *inputs: Tensor) -> tuple[Tensor, Tensor, torch.Size]:
        """Check raw inputs (ordered as ``in_keys``) and encode them.

        Returns the observation tokens ``[B, T, D]``, the z-scored anchor ``[B, A]`` and the
        leading batch shape of the inputs (flattened into ``B``).
        """
        if len(inputs) != len(self.in_keys):
            raise ValueError(
                f"expected {len(self.in_keys)} inputs {self.in_keys}, got {len(inputs)}"
            )
        n_enc = len(self.observation_encoder.in_keys)
        observations = inputs[:n_enc]
        anchor = inputs[self._anchor_input] if self._anchor_input is not None else inputs[n_enc]
        batch = self.observation_encoder.check(*observations)
        if self._anchor_input is None:
            check_input(self.anchor_key, anchor, [self.action_dim])
        check_batch([self.in_keys[0], self.anchor_key], [batch, anchor.shape[:-1]])
        memory = self.encode(*observations)
        memory = memory.reshape(-1, *memory.shape[-2:])  # [B, T, D]
        anchor = self.action_normalizer(anchor.reshape(-1, self.action_dim))  # [B, A]
        return memory, anchor, batch

    def level_actions(self, level: int, waypoints: Tensor) -> Tensor:
        """Raw waypoints of ``level`` inside the horizon, ``[B, n, A]`` at ``tree.timesteps(level)``,
        from its z-scored outputs ``[B, N, k, A]``."""
        n = self.tree.timesteps(level).numel()
        return self.action_normalizer.inverse(waypoints.flatten(1, 2)[:, :n])

    def levels(self, *inputs: Tensor) -> list[Tensor]:
        """Raw waypoints of every level for inputs ``[B, ...]``: level ``l`` is ``[B, n, A]`` at the
        action steps ``tree.timesteps(l)`` (``k**(l+1)`` of them in a full tree; the last is the chunk)."""
        memory, anchor, _ = self.prepare(*inputs)
        return [
            self.level_actions(level, waypoints)
            for level, waypoints in enumerate(self.unroll(memory, anchor))
        ]

    def forward(self, *inputs: Tensor, depth: int | None = None) -> Tensor:
        """Raw action chunk ``[..., H, A]``; below full depth, the coarse anchors of that level
        (``[..., n, A]`` at the steps ``tree.timesteps(depth - 1)``)."""
        memory, anchor, batch = self.prepare(*inputs)
        waypoints = self.unroll(memory, anchor, depth)  # per level [B, N, k, A]
        chunk = self.level_actions(len(waypoints) - 1, waypoints[-1])  # [B, H, A] at full depth
        return chunk.reshape(*batch, *chunk.shape[1:])


class ChunkActor(TensorDictModule):
    """A TorchRL actor around a chunking policy module: its ``in_keys`` in, ``"action_chunk"``
    ``[..., H, A]`` out; a missing observation raises naming the keys and the expected shapes.

    The module needs ``in_keys``, ``input_shapes()`` and ``horizon``.
    """

    def __init__(self, policy: nn.Module, out_key: NestedKey = ACTION_CHUNK) -> None:
        super().__init__(policy, in_keys=policy.in_keys, out_keys=[out_key])

    @property
    def action_horizon(self) -> int:
        """Consecutive actions per chunk, what the executors step through."""
        return self.module.horizon

    def forward(self, tensordict: TensorDictBase, *args, **kwargs) -> TensorDictBase:
        missing = [key for key in self.in_keys if tensordict.get(key, None) is None]
        if missing:
            raise missing_keys_error(missing, self.module.input_shapes(), tensordict)
        return super().forward(tensordict, *args, **kwargs)


class CascadeActor(ChunkActor):
    """TorchRL actor around :class:`RecursiveCascadePolicy`.

    ``in_keys``: the policy's observation keys (low-dimensional entries, camera images, the
    anchor); ``out_keys``: ``["action_chunk"]`` ``[..., H, A]`` in env units. Wrap it in
    :class:`torchrl.modules.MultiStepActorWrapper` to execute chunks in an env.
    """

    def __init__(self, policy: RecursiveCascadePolicy, out_key: NestedKey = ACTION_CHUNK) -> None:
        super().__init__(policy, out_key)

    @property
    def policy(self) -> RecursiveCascadePolicy:
        return self.module
