"""The README's "Compose it yourself" example runs as written."""

import re
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def test_readme_example_runs():
    section = README.read_text().split("## Compose it yourself", 1)[1]
    (code,) = re.findall(r"```python\n(.*?)```", section, flags=re.S)[:1]
    namespace: dict = {}
    exec(compile(code, str(README), "exec"), namespace)
    assert namespace["chunk"].shape == (1, 16, 8)
    assert namespace["coarse"].shape == (1, 4, 8)
    assert namespace["tokens"].shape == (32, 2, 128)
    assert torch.isfinite(namespace["chunk"]).all()


def test_architecture_example_runs():
    doc = ROOT / "docs" / "architecture.md"
    section = doc.read_text().split("## Compose the modules in your own pipeline", 1)[1]
    (code,) = re.findall(r"```python\n(.*?)```", section, flags=re.S)[:1]
    namespace: dict = {}
    with torch.no_grad():
        exec(compile(code, str(doc), "exec"), namespace)
    assert namespace["tokens"].shape == (2, 11, 256)
    assert [lv.shape for lv in namespace["levels"]] == [(2, 1, 4, 8), (2, 4, 4, 8)]
    assert namespace["anchors"].shape == (2, 4, 8)
