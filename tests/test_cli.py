"""The ``fourierpc`` command line: help, config resolution, shipped configs, typos."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from fourierpc.cli.main import COMMANDS, LIGHTNING_VERBS, FourierCLI, config_dir, list_configs, main, resolve_config

SHIPPED = [name for name in list_configs() if not name.startswith("encoders/")]


def test_help_lists_every_verb(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for verb in [*LIGHTNING_VERBS, *COMMANDS]:
        assert f"  {verb} " in out, verb


def test_console_script_and_module_entry_point():
    out = subprocess.run([sys.executable, "-m", "fourierpc", "--help"], capture_output=True, text=True, check=True)
    assert "fourierpc commands:" in out.stdout
    assert (
        "precision.yaml"
        in subprocess.run(
            [sys.executable, "-m", "fourierpc", "configs"], capture_output=True, text=True, check=True
        ).stdout
    )


def test_configs_lists_each_shipped_config_with_a_description(capsys):
    assert main(["configs"]) == 0
    out = capsys.readouterr().out
    for name, desc in list_configs().items():
        assert name in out
        assert desc, f"{name} has no '# description' first line"


def test_resolve_config_finds_shipped_and_keeps_paths(tmp_path):
    assert resolve_config("precision.yaml") == str(config_dir() / "precision.yaml")
    assert resolve_config("precision") == str(config_dir() / "precision.yaml")
    own = tmp_path / "mine.yaml"
    own.write_text("{}")
    assert resolve_config(str(own)) == str(own)
    with pytest.raises(FileNotFoundError, match="nope.yaml"):
        resolve_config("nope.yaml")


def test_unknown_config_and_unknown_verb_fail_clearly(capsys):
    assert main(["fit", "--config", "nope.yaml"]) == 2
    err = capsys.readouterr().err
    assert "nope.yaml" in err and "precision.yaml" in err
    assert main(["frobnicate"]) == 2
    assert "unknown command 'frobnicate'" in capsys.readouterr().err


@pytest.mark.parametrize("config", SHIPPED)
def test_print_config_of_every_shipped_config_parses_back(config, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        FourierCLI(["fit", "--config", config, "--print_config"])
    assert exc.value.code in (0, None)
    printed = capsys.readouterr().out
    data = yaml.safe_load(printed)
    assert data["model"]["class_path"].endswith("DiffusionPolicy")
    # The printed config is itself a valid config (anomalib #1737: it must not be rejected).
    path = tmp_path / "printed.yaml"
    path.write_text(printed)
    with pytest.raises(SystemExit) as exc:
        FourierCLI(["fit", "--config", str(path), "--print_config"])
    assert exc.value.code in (0, None)


def test_config_typo_names_the_key(tmp_path, capsys):
    cfg = yaml.safe_load((config_dir() / "precision.yaml").read_text())
    cfg["model"].setdefault("init_args", {})["horizn"] = 8
    path = tmp_path / "typo.yaml"
    path.write_text(yaml.safe_dump(cfg))
    with pytest.raises(SystemExit) as exc:
        FourierCLI(["fit", "--config", str(path), "--print_config"])
    assert exc.value.code not in (0, None)
    assert "horizn" in capsys.readouterr().err


def test_every_shipped_yaml_is_valid_yaml():
    for path in Path(config_dir()).rglob("*.yaml"):
        assert yaml.safe_load(path.read_text()) is not None, path


def test_extends_chain_puts_bases_first(tmp_path):
    from fourierpc.cli.main import config_chain

    chain = [Path(p).name for p in config_chain("precision_dp3_noff.yaml")]
    assert chain == ["precision.yaml", "precision_dp3.yaml", "precision_dp3_noff.yaml"]
    loop = tmp_path / "a.yaml"
    loop.write_text(f"# extends: {loop}\n{{}}\n")
    with pytest.raises(ValueError, match="extends itself"):
        config_chain(str(loop))


def test_noff_config_swaps_only_the_feature_map(capsys):
    with pytest.raises(SystemExit):
        FourierCLI(["fit", "--config", "precision_noff.yaml", "--print_config"])
    cfg = yaml.safe_load(capsys.readouterr().out)
    enc = cfg["model"]["init_args"]["encoder"]
    assert enc["class_path"].endswith("PointPatch")
    assert enc["init_args"]["point_features"]["class_path"].endswith("CartesianFeatures")
    assert cfg["data"]["class_path"].endswith("PrecisionDataModule")


def test_checkpoint_dir_follows_default_root_dir(capsys):
    with pytest.raises(SystemExit):
        FourierCLI(["fit", "--config", "precision.yaml", "--trainer.default_root_dir=runs/seed7", "--print_config"])
    cfg = yaml.safe_load(capsys.readouterr().out)
    dirs = [cb["init_args"]["dirpath"] for cb in cfg["trainer"]["callbacks"] if "dirpath" in cb.get("init_args", {})]
    assert dirs and all(d == "runs/seed7/checkpoints" for d in dirs), dirs


def test_history_and_memory_frame_are_linked_from_data_into_the_model(tmp_path):
    cli = FourierCLI(
        ["--config", "precision.yaml", "--data.init_args.history=2", "--data.init_args.memory_frame=true",
         f"--trainer.default_root_dir={tmp_path}", "--trainer.callbacks=[]", "--trainer.logger=false"],
        run=False,
    )  # fmt: skip
    assert cli.datamodule.history == 2 and cli.datamodule.memory_frame is True
    assert cli.model.model.history == 2 and cli.model.model.memory_frame is True
