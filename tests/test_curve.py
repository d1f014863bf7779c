"""Learning curves from rollout JSON: grouping by step, the numbers against a hand count, ``report --curve``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fourierpc.analysis.curve import build_curve, checkpoint_step
from fourierpc.analysis.report import OVERALL, load_rollout
from fourierpc.cli.main import main


def _rollout(path: Path, method: str, checkpoint: str, task: str, wins: int, n: int = 10, **extra) -> Path:  # noqa: ANN003
    doc = {
        "schema": "fourierpc.rollout/1",
        "checkpoint": checkpoint,
        "method": method,
        "env": "maniskill",
        "env_kwargs": {"env_id": task},
        "seed": 2000,
        "episodes": [
            {
                "episode": i,
                "seed": 2000 + i,
                "success": i < wins,
                "task": task,
                "error": None,
                "metrics": {"object_goal_distance_mm": 10.0 * (i + 1)},
            }
            for i in range(n)
        ],
        "summary": {},
        "extra": extra,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))
    return path


def test_step_from_the_fit_end_record_or_the_checkpoint_name() -> None:
    assert checkpoint_step({"checkpoint": "/r/checkpoints/step=4000", "extra": {"global_step": 4000}}) == 4000
    assert checkpoint_step({"checkpoint": "/r/checkpoints/epoch=1-step=2000.ckpt", "extra": {}}) == 2000
    assert checkpoint_step({"checkpoint": "/r/checkpoints/epoch=3-step=500.ckpt"}) == 500
    with pytest.raises(ValueError, match=r"/r/x\.json.*last\.ckpt"):
        checkpoint_step({"checkpoint": "/r/checkpoints/last.ckpt", "_path": "/r/x.json"})


def test_one_report_per_step_with_the_hand_counted_rates(tmp_path: Path) -> None:
    files = []
    # one training seed, two tasks, two checkpoints per arm: the IQM of one seed's episodes is its success rate
    for arm, method in (("ff", "PointPatch+FF"), ("cart", "PointPatch")):
        for step, wins in ((2000, {"A": 3, "B": 5}), (4000, {"A": 6, "B": 9})):
            for task, k in wins.items():
                if arm == "cart":
                    k = max(k - 3, 0)
                ckpt = f"/runs/{arm}/checkpoints/epoch=1-step={step}.ckpt"
                files.append(_rollout(tmp_path / f"{arm}_{step}_{task}.json", method, ckpt, task, k))
    curve = build_curve([load_rollout(f) for f in files], n_boot=2000)
    assert curve.steps == [2000, 4000]
    assert curve.methods == ["PointPatch", "PointPatch+FF"] and curve.pairs == {"PointPatch+FF": "PointPatch"}
    assert curve.tasks == ["A", "B"]
    ff4 = curve.reports[4000].cells["PointPatch+FF"]
    assert ff4["A"].mean == pytest.approx(0.6) and ff4["B"].mean == pytest.approx(0.9)
    assert ff4[OVERALL].mean == pytest.approx(0.75)  # (6 + 9) / 20 episodes
    assert curve.reports[2000].cells["PointPatch"]["A"].mean == pytest.approx(0.0)
    # distances 10, 20, ..., 100 mm in every file: the median is 55 mm
    assert curve.median_distance(2000, "PointPatch", "B") == pytest.approx(55.0)
    md = curve.to_markdown()
    assert "| 4,000 |" in md and "object_goal_distance_mm" in md and "(1 seed)" in md
    fig = curve.figure()
    # success panels for A, B and overall, distance panels for A and B, for each of the two methods
    assert len(fig.data) == 2 * (3 + 2)
    ff_overall = [t for t in fig.data if t.name == "PointPatch+FF" and t.xaxis == "x3"][0]
    assert list(ff_overall.x) == [2000, 4000] and ff_overall.y[1] == pytest.approx(100 * ff4[OVERALL].iqm)
    assert ff_overall.y[1] == pytest.approx(75.0, abs=3.0)
    assert ff_overall.line.dash == "dash"


def test_report_curve_cli_names_methods_by_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for demos in (50, 150):
        for step in (2000, 4000):
            _rollout(
                tmp_path / f"d{demos}" / "rollouts" / f"s{step}.json",
                "PointPatch+FF",
                f"/runs/d{demos}/checkpoints/step={step}",
                "PullCube-v1",
                wins=demos // 25 + step // 1000,
                global_step=step,
            )
    out = tmp_path / "out"
    args = ["report", "--curve", "--n-boot", "500", "--out", str(out), "--name", "c"]
    args += ["--as", "150 demos", str(tmp_path / "d150"), "--as", "50 demos", str(tmp_path / "d50")]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "| step | 150 demos | 50 demos |" in text
    # 150 demos at step 4000: 6 + 4 = 10 of 10 episodes
    data = json.loads((out / "c.json").read_text())
    assert data["steps"] == [2000, 4000]
    assert data["reports"]["4000"]["cells"]["150 demos"]["Overall"]["mean"] == pytest.approx(1.0)
    assert data["reports"]["2000"]["cells"]["50 demos"]["Overall"]["mean"] == pytest.approx(0.4)
    page = (out / "c.html").read_text()
    assert "<html>" in page and "optimiser step" in page


def test_report_curve_errors_name_the_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = _rollout(tmp_path / "r" / "x.json", "M", "/runs/m/checkpoints/last.ckpt", "A", 1)
    assert main(["report", "--curve", "--out", str(tmp_path / "o"), str(bad)]) == 2
    assert "x.json" in capsys.readouterr().err
    assert main(["report", "--curve", "--as", "M", str(tmp_path / "missing")]) == 2
    assert "missing" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["report", "--curve"])
    twice = ["report", "--out", str(tmp_path / "o"), "--as", "M", str(bad), "--as", "N", str(tmp_path / "r")]
    assert main(twice) == 2  # one file, two names: an error naming it, not a traceback
    err = capsys.readouterr().err
    assert "x.json" in err and "'M'" in err and "'N'" in err
