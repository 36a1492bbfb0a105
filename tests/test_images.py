"""Camera policies trained from scratch: crops, normalisation, pretrained trunks, bf16."""

import pytest
import torch
import torchvision
from torch import nn

from rcp_modules.data.buffer import make_replay_buffer
from rcp_modules.deploy.onnx_export import export_onnx, random_observations
from rcp_modules.deploy.onnx_parity import max_abs_error
from rcp_modules.deploy.onnx_policy import OnnxPolicy
from rcp_modules.policy.encoders import (
    CameraTokenizer,
    ImageCrop,
    SpatialSoftmax,
    centre_crop,
    random_crop,
)
from rcp_modules.policy.presets import preset
from rcp_modules.train.spec import PolicySpec, fit_normalization, load_backbone_weights
from rcp_modules.train.trainer import TrainConfig, Trainer, make_optimizer
from tests.helpers import ACTION_DIM

pytest.importorskip("onnxruntime")

CAMERA = "agentview_image"


def camera_spec(**model) -> PolicySpec:
    config = preset(
        "small", embed_dim=32, num_heads=4, num_blocks=1, encoder_layers=1, dropout=0.0, **model
    )
    return PolicySpec(
        model=config.to_dict(),
        action_dim=ACTION_DIM,
        state={"robot0_eef_pos": 3},
        cameras={CAMERA: [32, 32]},
    )


def camera_batch(n: int, horizon: int = 16):
    from tensordict import TensorDict

    return TensorDict(
        {
            "observation": {
                "robot0_eef_pos": torch.randn(n, 3),
                CAMERA: torch.randint(0, 256, (n, 3, 32, 32), dtype=torch.uint8),
                "anchor": torch.randn(n, ACTION_DIM),
            },
            "action": torch.randn(n, ACTION_DIM),
            "action_chunk": torch.randn(n, horizon, ACTION_DIM),
            "action_is_pad": torch.zeros(n, horizon, dtype=torch.bool),
        },
        [n],
    )


def test_random_crops_are_windows_of_each_image_at_independent_offsets():
    images = torch.arange(64 * 3 * 10 * 12).reshape(64, 3, 10, 12)
    crops = random_crop(images, 8)
    assert crops.shape == (64, 3, 8, 8)
    offsets = set()
    for image, crop in zip(images, crops, strict=True):
        top = int((crop[0, 0, 0] - image[0, 0, 0]) // 12)
        left = int((crop[0, 0, 0] - image[0, 0, 0]) % 12)
        torch.testing.assert_close(crop, image[:, top : top + 8, left : left + 8])
        offsets.add((top, left))
    assert len(offsets) > 5  # 3 x 5 possible offsets, 64 draws


def test_the_crop_is_random_in_training_and_central_in_evaluation():
    images = torch.randint(0, 256, (4, 3, 84, 84), dtype=torch.uint8)
    crop = ImageCrop((84, 84), 76)
    torch.testing.assert_close(crop.eval()(images), images[..., 4:80, 4:80])
    torch.testing.assert_close(centre_crop(images, 76), images[..., 4:80, 4:80])
    train = crop.train()(images)
    assert train.shape == (4, 3, 76, 76) and train.dtype == torch.uint8
    assert ImageCrop((84, 84), None)(images) is images
    with pytest.raises(ValueError, match=r"image_crop must be in \[1, 84\]"):
        ImageCrop((84, 84), 90)


def test_cropped_tokens_have_the_same_count_in_training_and_evaluation():
    tokenizer = CameraTokenizer((84, 84), 32, crop=76)
    images = torch.randint(0, 256, (2, 3, 84, 84), dtype=torch.uint8)
    train, evaluation = tokenizer.train()(images), tokenizer.eval()(images)
    assert train.shape == evaluation.shape == (2, tokenizer.num_tokens, 32)
    assert tokenizer.feature_size == (3, 3)  # 76 / 32, rounded up
    torch.testing.assert_close(tokenizer(images), evaluation)  # evaluation is deterministic


def test_group_norm_replaces_every_batchnorm():
    tokenizer = CameraTokenizer((32, 32), 32, group_norm=True)
    kinds = {type(m) for m in tokenizer.backbone.modules()}
    assert nn.GroupNorm in kinds and nn.BatchNorm2d not in kinds
    with pytest.raises(ValueError, match="group_norm must be False with frozen_batchnorm"):
        preset("small", group_norm=True, frozen_batchnorm=True)


def test_the_conv_trunk_is_a_small_groupnorm_cnn():
    tokenizer = CameraTokenizer((84, 84), 32, crop=76, trunk="conv")
    kinds = {type(m) for m in tokenizer.backbone.modules()}
    assert nn.GroupNorm in kinds and nn.BatchNorm2d not in kinds
    assert tokenizer.feature_size == (5, 5)  # four stride-2 convolutions: 76 -> 38 -> 19 -> 10 -> 5
    assert sum(p.numel() for p in tokenizer.backbone.parameters()) < 0.5e6
    resnet = CameraTokenizer((84, 84), 32, crop=76)
    assert sum(p.numel() for p in resnet.backbone.parameters()) > 10e6
    images = torch.randint(0, 256, (2, 3, 84, 84), dtype=torch.uint8)
    assert tokenizer.train()(images).shape == tokenizer.eval()(images).shape == (2, 25, 32)
    with pytest.raises(ValueError, match="group_norm and frozen_batchnorm are resnet18 options"):
        preset("small", camera_trunk="conv", group_norm=True)
    with pytest.raises(ValueError, match=r"camera_trunk must be one of \['resnet18', 'conv'\]"):
        preset("small", camera_trunk="vit")


def test_spatial_softmax_finds_the_peak_of_each_map():
    keypoints = SpatialSoftmax(channels=2, keypoints=2, size=(5, 7))
    with torch.no_grad():
        keypoints.maps.weight.copy_(torch.eye(2).view(2, 2, 1, 1))
        keypoints.maps.bias.zero_()
    features = torch.zeros(1, 2, 5, 7)
    features[0, 0, 0, 6] = features[0, 1, 4, 0] = 50.0  # top right; bottom left
    torch.testing.assert_close(keypoints(features), torch.tensor([[[1.0, -1.0], [-1.0, 1.0]]]))
    flat = keypoints(torch.zeros(3, 2, 5, 7))
    torch.testing.assert_close(flat, torch.zeros(3, 2, 2))  # uniform maps: the image centre


def test_keypoint_cameras_are_one_token_each_and_export(tmp_path):
    tokenizer = CameraTokenizer((84, 84), 32, crop=76, trunk="conv", keypoints=16)
    images = torch.randint(0, 256, (2, 3, 84, 84), dtype=torch.uint8)
    assert tokenizer.num_tokens == 1 and tokenizer.eval()(images).shape == (2, 1, 32)
    assert tokenizer.keypoints.grid.shape == (25, 2)  # over the trunk's 5 x 5 map
    policy = camera_spec(image_crop=28, camera_trunk="conv", camera_keypoints=8).build()
    assert policy.observation_encoder.num_tokens == 3  # robot0_eef_pos, the anchor, the camera
    policy.eval()
    runtime = OnnxPolicy(export_onnx(policy, tmp_path / "keypoints.onnx", depth=2))
    observations = random_observations(policy, 3)
    assert max(max_abs_error(policy, runtime.run, observations, 2, (1, 3)).values()) <= 1e-4
    with pytest.raises(ValueError, match="camera_keypoints must be None"):
        preset("small", camera_keypoints=0)


def test_resnet18_weights_for_the_conv_trunk_are_refused(tmp_path):
    weights = tmp_path / "resnet18.pt"
    torch.save(torchvision.models.resnet18(weights=None).state_dict(), weights)
    buffer = make_replay_buffer(camera_batch(8), 4)
    with pytest.raises(ValueError, match="but the camera trunk is 'conv'"):
        Trainer(
            camera_spec(camera_trunk="conv"),
            TrainConfig(backbone_weights=str(weights)),
            buffer,
            None,
            tmp_path / "c.pt",
        )


@pytest.mark.parametrize("trunk", [pytest.param("resnet18", marks=pytest.mark.slow), "conv"])
def test_the_exported_graph_does_the_centre_crop(tmp_path, trunk):
    policy = camera_spec(image_crop=28, camera_trunk=trunk).build().eval()
    observations = random_observations(policy, 3)
    path = export_onnx(policy, tmp_path / "crop.onnx", depth=2)
    runtime = OnnxPolicy(path)
    assert max(max_abs_error(policy, runtime.run, observations, 2, (1, 3)).values()) <= 1e-4


def test_frozen_batchnorm_on_random_weights_is_refused(tmp_path):
    data = camera_batch(8)
    buffer = make_replay_buffer(data, 4)
    with pytest.raises(ValueError, match="frozen_batchnorm=True with random camera weights"):
        Trainer(camera_spec(frozen_batchnorm=True), TrainConfig(), buffer, None, tmp_path / "c.pt")
    weights = tmp_path / "resnet18.pt"
    torch.save(torchvision.models.resnet18(weights=None).state_dict(), weights)
    config = TrainConfig(backbone_weights=str(weights))
    Trainer(camera_spec(frozen_batchnorm=True), config, buffer, None, tmp_path / "c.pt")


def test_pretrained_trunks_load_and_train_at_the_backbone_rate(tmp_path):
    torch.manual_seed(1)
    resnet = torchvision.models.resnet18(weights=None)
    weights = tmp_path / "resnet18.pt"
    torch.save(resnet.state_dict(), weights)
    policy = camera_spec().build()
    random_groups = make_optimizer(policy, TrainConfig()).param_groups
    assert [g["lr"] for g in random_groups] == [3e-4]  # random weights: the main rate
    load_backbone_weights(policy, weights)
    trunk = policy.observation_encoder.cameras[0].backbone
    torch.testing.assert_close(trunk[0].weight, resnet.conv1.weight)
    torch.testing.assert_close(trunk[7][1].bn2.running_var, resnet.layer4[1].bn2.running_var)
    groups = make_optimizer(policy, TrainConfig(backbone_weights=str(weights))).param_groups
    assert [g["lr"] for g in groups] == [3e-4, 3e-5]
    assert sum(p.numel() for p in groups[1]["params"]) == sum(p.numel() for p in trunk.parameters())
    torch.save({"conv1.weight": torch.zeros(1)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a torchvision resnet18 state_dict"):
        load_backbone_weights(policy, tmp_path / "other.pt")


def test_a_bf16_step_trains_float32_weights(tmp_path):
    data = camera_batch(16)
    spec = camera_spec(image_crop=28)
    config = TrainConfig(batch_size=4, precision="bf16", steps=2, warmup_steps=1)
    trainer = Trainer(spec, config, make_replay_buffer(data, 4), None, tmp_path / "c.pt")
    fit_normalization(trainer.policy, data)
    before = [p.detach().clone() for p in trainer.policy.parameters()]
    _, loss, grad_norm = trainer.train_step()
    assert loss.dtype == torch.float32 and torch.isfinite(loss) and torch.isfinite(grad_norm)
    assert all(p.dtype == torch.float32 for p in trainer.policy.parameters())
    assert any(
        not torch.equal(a, b) for a, b in zip(before, trainer.policy.parameters(), strict=True)
    )
    with pytest.raises(ValueError, match=r"train\.precision must be one of"):
        TrainConfig(precision="fp16")


def test_specs_of_earlier_checkpoints_take_the_new_fields_defaults():
    spec = camera_spec()
    old = dict(spec.model)
    for field in ("group_norm", "image_crop", "camera_trunk"):
        old.pop(field)
    assert (
        PolicySpec(
            model=old, action_dim=ACTION_DIM, cameras=spec.cameras, state=spec.state
        ).to_dict()
        == spec.to_dict()
    )
    with pytest.raises(ValueError, match=r"RCPConfig has no fields \['future'\]"):
        PolicySpec(model={**old, "future": 1}, action_dim=ACTION_DIM)


def convolution_macs(trunk: nn.Module, size: int) -> int:
    """Multiply-adds of a trunk's convolutions for one ``size`` x ``size`` image."""
    macs = []

    def count(conv, _inputs, output):
        k = conv.kernel_size[0] * conv.kernel_size[1]
        macs.append(output.numel() * conv.in_channels // conv.groups * k)

    hooks = [m.register_forward_hook(count) for m in trunk.modules() if isinstance(m, nn.Conv2d)]
    with torch.no_grad():
        trunk.eval()(torch.zeros(1, 3, size, size))
    for hook in hooks:
        hook.remove()
    return sum(macs)


def test_the_conv_trunk_costs_a_tenth_of_resnet18():
    """docs/architecture.md's figure: 23 M against 247 M multiply-adds at 76x76."""
    conv = convolution_macs(CameraTokenizer((84, 84), 32, crop=76, trunk="conv").backbone, 76)
    resnet = convolution_macs(CameraTokenizer((84, 84), 32, crop=76).backbone, 76)
    assert round(conv / 1e6) == 23 and round(resnet / 1e6) == 247
