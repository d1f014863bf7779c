"""Command-line errors a new user meets: one clear line naming what and where, rc 2 (usage) or 1 (data)."""

from __future__ import annotations

from pathlib import Path

import pytest

from fourierpc.cli.main import main


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--num", "0"], "--num: must be in [1, inf), got 0"),
        (["--num", "-3"], "--num: must be in [1, inf), got -3"),
        (["--clearance", "0"], "--clearance: must be in (0, 0.05], got 0"),
        (["--clearance", "1.0"], "--clearance: must be in (0, 0.05], got 1.0"),
        (["--clearance", "nan"], "--clearance: must be in (0, 0.05], got nan"),
        (["--voxel-size", "-1"], "--voxel-size: must be in (0, inf)"),
        (["--num", "two"], "--num: expected an integer, got 'two'"),
    ],
)
def test_demos_arguments_are_usage_errors(args: list[str], needle: str, capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["demos", "precision", *args])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


@pytest.mark.parametrize("verb", ["rollout", "spectrum"])
def test_a_file_that_is_no_checkpoint_gets_one_line(verb: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    fake = tmp_path / "fake.ckpt"
    fake.write_text("hi\n")
    before = fake.read_bytes()
    if verb == "rollout":
        code = main(["rollout", "--ckpt", str(fake), "--env", "precision", "--episodes", "1"])
    else:
        code = main(["spectrum", "--ckpt", str(fake), "--data", "precision.yaml", "--frames", "2"])
    err = capsys.readouterr().err.strip()
    assert code == 1  # a data error
    assert "is not a checkpoint file" in err and str(fake) in err
    assert len(err.splitlines()) == 1, err
    assert fake.read_bytes() == before  # nothing the user had is modified


def test_yaml_syntax_error_names_the_file_line_and_column(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("trainer:\n  max_epochs: [1\n")
    assert main(["fit", "--config", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert f"{bad}: YAML syntax error at line 3, column 1" in err and "<unicode string>" not in err


def test_unknown_short_class_name_lists_the_closest(capsys: pytest.CaptureFixture) -> None:
    assert main(["fit", "--model.init_args.encoder.class_path=PointPatchX"]) == 2
    err = capsys.readouterr().err
    assert "unknown class 'PointPatchX'; did you mean PointPatch" in err and "Traceback" not in err


def test_negative_max_steps_is_one_line(capsys: pytest.CaptureFixture) -> None:
    assert main(["fit", "--trainer.max_steps=-5", "--data.init_args.num_demos=2", "--trainer.logger=false"]) == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(errors) == 1 and "max_steps" in errors[0] and "-5" in errors[0]


def _damaged_cache(root: Path) -> Path:
    import os

    from fourierpc.data import EpisodeWriter
    from reliability._helpers import tiny_episodes

    cache = root / "cache"
    with EpisodeWriter(cache, {"source": "test"}) as w:
        for ep in tiny_episodes(4):
            w.add(ep)
    data = cache / "episodes.h5"
    size = data.stat().st_size
    with data.open("r+b") as f:  # same size, HDF5 signature intact, the middle overwritten
        f.seek(size // 3)
        f.write(os.urandom(size // 3))
    return cache


def test_damaged_cache_is_one_line_with_a_rebuild_hint(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from reliability._helpers import fit_config

    cache = _damaged_cache(tmp_path)
    before = (cache / "episodes.h5").read_bytes()
    for verb in ("info", "check"):
        assert main(["data", verb, str(cache)]) == 1
        cap = capsys.readouterr()
        last = (cap.out + cap.err).strip().splitlines()[-1]
        assert str(cache) in last and "delete its folder" in last and "Traceback" not in cap.err
    assert main(["fit", "--config", str(fit_config(tmp_path, max_steps=2)), "--trainer.logger=false"]) == 1
    errors = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert len(errors) == 1 and "delete its folder" in errors[0]
    assert (cache / "episodes.h5").read_bytes() == before  # nothing the user had is modified
