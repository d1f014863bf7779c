from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from test_data_real import make_folder

from fourierpc.cli.main import COMMANDS, main
from fourierpc.data import Episode, EpisodeCache, EpisodeWriter


@pytest.fixture
def cache(tmp_path: Path) -> Path:
    rng = np.random.default_rng(0)
    path = tmp_path / "cache"
    with EpisodeWriter(path, {"preprocess": {"crop_min": [-0.5, -0.5, 0.0], "crop_max": [0.5, 0.5, 1.0]}}) as w:
        for i, (n0, n1) in enumerate([(100, 120), (80, 300)]):
            pts = [rng.uniform(-0.4, 0.4, size=(n, 3)).astype(np.float32) for n in (n0, n1)]
            acts = np.array([[i, -1.0], [2.0 * i, 3.0]], np.float32)
            w.add(Episode(points=pts, actions=acts, goal=f"stack cup {i}", task="stack" if i else "drawer"))
    return path


def test_verb_registered() -> None:
    assert "data" in COMMANDS


def test_info_cache(cache: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["data", "info", str(cache)]) == 0
    out = capsys.readouterr().out
    assert "episodes: 2" in out and "frames: 4" in out
    assert "'stack cup 0': 1 episodes" in out and "drawer: 1 episodes" in out and "stack: 1 episodes" in out
    assert "action[0]: [0, 2]" in out and "action[1]: [-1, 3]" in out
    assert "cloud sizes: min 80, median 110, mean 150, max 300" in out
    extents = EpisodeCache(cache).extent()
    assert "point extents (m, world frame):" in out
    assert f"x: {extents[0][0]:+.4f} .. {extents[1][0]:+.4f}" in out and -0.4 <= extents[0][0] < extents[1][0] <= 0.4


def test_info_recording(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rec = make_folder(tmp_path / "rec", episodes=2, frames=3)
    assert main(["data", "info", str(rec)]) == 0
    out = capsys.readouterr().out
    assert "episodes: 2" in out and "frames: 6" in out and "left (depth 12x16)" in out
    assert "'put the red cube in drawer 1': 1 episodes" in out
    acts = np.concatenate([np.load(rec / f"ep0{i}" / "actions.npy") for i in range(2)])
    assert f"action[3]: [{acts[:, 3].min():.4g}, {acts[:, 3].max():.4g}]" in out


def test_show_writes_html_with_cloud_and_crop(cache: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "views" / "v.html"
    assert main(["data", "show", str(cache), "--episode", "1", "--frame", "1", "--out", str(out)]) == 0
    assert "300 points" in capsys.readouterr().out
    html = out.read_text()
    assert "plotly" in html.lower() and '"name":"cloud"' in html and '"name":"crop box"' in html
    assert '<script src="https://cdn.plot.ly' not in html and len(html) > 1_000_000  # plotly.js inline (offline)
    assert not [p for p in out.parent.iterdir() if p.name.endswith(".part")]
    assert main(["data", "show", str(cache), "--episode", "5", "--out", str(out)]) == 2
    assert "episode 5 out of range" in capsys.readouterr().err


def test_show_recording_preprocesses(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rec = make_folder(tmp_path / "rec", episodes=1, frames=2)
    out = tmp_path / "r.html"
    args = ["data", "show", str(rec), "--frame", "1", "--out", str(out), "--crop-min", "-1", "-1", "-1"]
    assert main([*args, "--crop-max", "1", "1", "1", "--voxel-size", "0.02"]) == 0
    n = int(re.search(r"\((\d+) points\)", capsys.readouterr().out).group(1))
    assert 0 < n < 2 * 12 * 16 and '"name":"crop box"' in out.read_text()


def test_check_clean_and_broken(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rec = make_folder(tmp_path / "rec", episodes=2, frames=3)
    assert main(["data", "check", str(rec)]) == 0
    assert "no problems found" in capsys.readouterr().out
    (rec / "ep01" / "depth" / "wrist" / "000002.png").unlink()
    (rec / "ep00" / "rgb" / "left" / "000000.png").write_bytes(b"not a png")
    assert main(["data", "check", str(rec)]) == 1
    out = capsys.readouterr().out
    assert re.search(r"error: .*ep01/depth/wrist/000002\.png frame 2: depth: .*missing depth", out), out
    assert re.search(r"error: .*ep00/rgb/left/000000\.png frame 0: rgb: .*unreadable image", out), out
    assert "2 errors" in out


def test_check_cache(cache: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["data", "check", str(cache)]) == 0
    assert "ok:" in capsys.readouterr().out
    data = cache / "episodes.h5"
    data.write_bytes(data.read_bytes()[:-10])
    assert main(["data", "check", str(cache)]) == 1
    assert "differs from the" in capsys.readouterr().out


def test_convert(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rec = make_folder(tmp_path / "rec", episodes=2, frames=2)
    assert main(["data", "convert", str(rec), str(tmp_path / "h5")]) == 0
    assert "wrote 2 episodes" in capsys.readouterr().out
    assert sorted(p.name for p in (tmp_path / "h5").iterdir()) == ["episode_000000.h5", "episode_000001.h5"]
    assert main(["data", "check", str(tmp_path / "h5")]) == 0
    assert main(["data", "convert", str(rec), str(tmp_path / "h5")]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["data", "convert", str(rec), str(tmp_path / "h5"), "--overwrite"]) == 0


@pytest.mark.parametrize("bad", ["zero", "nan"])
def test_convert_refuses_what_check_reports_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], bad: str
) -> None:
    """Depth all zero or all NaN in two frames: ``data check`` errors, so ``data convert`` refuses with them."""
    rec = make_folder(tmp_path / "rec", episodes=2, frames=3, npy_depth=True)
    value = 0.0 if bad == "zero" else np.nan
    for t in (1, 2):  # every camera of ep01 frames 1 and 2: no point left
        for cam in ("left", "wrist"):
            np.save(rec / "ep01" / "depth" / cam / f"{t:06d}.npy", np.full((12, 16), value, np.float32))
    assert main(["data", "check", str(rec)]) == 1
    checked = capsys.readouterr().out
    errors = [line for line in checked.splitlines() if line.startswith("error:")]
    assert len(errors) == 2 and "2 errors" in checked
    out = tmp_path / "h5"
    assert main(["data", "convert", str(rec), str(out)]) == 1
    cap = capsys.readouterr()
    assert "2 error(s) found by `fourierpc data check`; nothing written" in cap.err
    for line in errors:  # the very errors check printed: file, episode, frame and key
        assert line in cap.err
    assert re.search(r"ep01/depth/\S+ frame 1: depth: no point left after preprocessing", cap.err), cap.err
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["rec"]  # no temp folder left
    # an existing output is kept as it was when --overwrite is refused
    out.mkdir()
    (out / "keep.txt").write_text("old")
    assert main(["data", "convert", str(rec), str(out), "--overwrite"]) == 1
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["h5", "rec"]
    # warnings stay warnings: one frame with a few NaN pixels converts, and the warning is printed
    d = np.load(rec / "ep00" / "depth" / "left" / "000000.npy")
    d[5, 5:8] = np.nan
    np.save(rec / "ep00" / "depth" / "left" / "000000.npy", d)
    for t in (1, 2):
        for cam in ("left", "wrist"):
            np.save(rec / "ep01" / "depth" / cam / f"{t:06d}.npy", d)
    assert main(["data", "convert", str(rec), str(tmp_path / "h5b")]) == 0
    printed = capsys.readouterr().out
    assert "warning: " in printed and "3 NaN/inf pixels (dropped)" in printed and "wrote 2 episodes" in printed
