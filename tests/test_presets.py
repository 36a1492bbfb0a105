import pytest

from rcp_modules.keys import camera_key
from rcp_modules.policy.cascade import RecursiveCascadePolicy
from rcp_modules.policy.presets import preset

# Paper Table A.1: one 224x224 camera and proprioception.
TABLE_A1 = {
    "small": ({"depth": 2, "embed_dim": 128, "num_heads": 4, "num_blocks": 4}, 12.84e6),
    "base": ({"depth": 2, "embed_dim": 256, "num_heads": 8, "num_blocks": 6}, 19.76e6),
    "large": ({"depth": 3, "embed_dim": 512, "num_heads": 8, "num_blocks": 12}, 70.34e6),
}


@pytest.mark.parametrize("name", sorted(TABLE_A1))
def test_preset_matches_table_a1(name):
    fields, params = TABLE_A1[name]
    config = preset(name)
    assert config.k == 4
    assert {f: getattr(config, f) for f in fields} == fields
    policy = RecursiveCascadePolicy(
        config, action_dim=14, camera_shapes={camera_key("head"): (224, 224)}
    )
    count = sum(p.numel() for p in policy.parameters())
    assert abs(count - params) / params < 0.05, f"{name}: {count} parameters, paper {params:.0f}"


def test_overrides():
    config = preset("base", depth=3, dropout=0.0)
    assert (config.depth, config.dropout, config.embed_dim, config.horizon) == (3, 0.0, 256, 64)


def test_unknown_preset_and_field():
    with pytest.raises(ValueError, match=r"unknown preset 'huge'.*\['base', 'large', 'small'\]"):
        preset("huge")
    with pytest.raises(ValueError, match=r"unknown RCPConfig fields \['width'\]"):
        preset("small", width=3)
