"""Every shipped comparison flips one switch: a ``*_noff`` config differs from its partner in the point features alone.

The configs are resolved the way a user sees them (``fourierpc fit --config X --print_config``, the whole
``extends`` chain merged), then compared key by key.
"""

from __future__ import annotations

from typing import Any

import pytest
import yaml

from fourierpc.cli.main import list_configs, main

PAIRS = sorted(
    (c.replace("_noff", ""), c) for c in list_configs() if c.endswith("_noff.yaml") and not c.startswith("encoders/")
)
"""(Fourier-feature config, its Cartesian baseline) for every shipped ``*_noff.yaml``."""

ONE_SWITCH = {
    "precision.yaml": ("precision_proprio_ff.yaml", "model.init_args.proprio_fourier"),
}
"""Configs that measure one other lever each: (partner, the one key that differs)."""


def _resolved(config: str, capsys: pytest.CaptureFixture[str]) -> dict[str, Any]:
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(["fit", "--config", config, "--print_config"])
    return yaml.safe_load(capsys.readouterr().out)


def _flat(tree: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(tree, dict):
        out: dict[str, Any] = {}
        for key, value in tree.items():
            out.update(_flat(value, f"{prefix}.{key}" if prefix else str(key)))
        return out
    if isinstance(tree, list) and tree and all(isinstance(v, dict) for v in tree):
        out = {}
        for i, value in enumerate(tree):
            out.update(_flat(value, f"{prefix}.{i}"))
        return out
    return {prefix: tree}


def _differences(a: dict[str, Any], b: dict[str, Any]) -> set[str]:
    fa, fb = _flat(a), _flat(b)
    keys = {k for k in fa.keys() | fb.keys() if fa.get(k) != fb.get(k)}
    # the run folder (and the checkpoint folders that follow it) is each config's own
    return {k for k in keys if not k.endswith(("default_root_dir", ".dirpath"))}


def test_there_are_pairs_to_check() -> None:
    assert ("precision.yaml", "precision_noff.yaml") in PAIRS and len(PAIRS) >= 4


@pytest.mark.parametrize(("ff", "noff"), PAIRS)
def test_fourier_and_cartesian_configs_differ_in_the_point_features_only(ff, noff, capsys) -> None:  # noqa: ANN001
    diff = _differences(_resolved(ff, capsys), _resolved(noff, capsys))
    features = "model.init_args.encoder.init_args.point_features."
    assert diff, f"{ff} and {noff} do not differ at all"
    assert all(k.startswith(features) for k in diff), f"{ff} vs {noff} differ beyond the point features: {sorted(diff)}"
    assert f"{features}class_path" in diff


@pytest.mark.parametrize("base", sorted(ONE_SWITCH))
def test_lever_configs_flip_one_key(base, capsys) -> None:  # noqa: ANN001
    other, key = ONE_SWITCH[base]
    assert _differences(_resolved(base, capsys), _resolved(other, capsys)) == {key}
