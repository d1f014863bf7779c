"""The studies report through fourierpc.analysis: `learning_curve.py study` rebuilt from rollouts on disk.

The runs of the three-seed studies (fifth and sixth rounds of the experiments log) are not in the repository,
but their JSON (`docs/figures/precision_study*.json`, written by the study's former bootstrap table) keeps each
run's success count and final distances per clearance. The binomial bootstrap depends only on those counts,
so rollouts rebuilt from them must give the published IQM and intervals exactly when reported by
`fourierpc.analysis.build_report`.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ROOT / "docs" / "figures"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"studies_{name}", ROOT / "studies" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _fake_runs(tmp_path: Path, lc, published: Path) -> tuple[list[Path], list[Path], dict]:
    """Run folders whose curve files already hold the published outcomes (so nothing is evaluated)."""
    from fourierpc.sim.results import EpisodeRecord, EvalResult, write_results

    table = json.loads(published.read_text())
    step, episodes = table["step"], table["episodes"]
    groups = {
        "FF": ["AJ_ff_seed0", "AL_ff_seed1", "AN_ff_seed2"],
        "no FF": ["AK_noff_seed0", "AM_noff_seed1", "AO_noff_seed2"],
    }
    runs: dict[str, list[Path]] = {}
    for group, names in groups.items():
        for i, name in enumerate(names):
            run = tmp_path / "curves" / name
            (run / "checkpoints").mkdir(parents=True)
            (run / "checkpoints" / f"step{step:06d}.ckpt").write_bytes(b"")  # found, never read
            runs.setdefault(group, []).append(run)
            for cond in table["conditions"]:
                clearance = cond["clearance_mm"]
                env_kwargs = {} if clearance == 4 else {"clearance": clearance / 1000.0}
                hits = cond[group]["per_seed"][i]
                dist = cond[group]["distance_mm"][i * episodes : (i + 1) * episodes]
                records = [
                    EpisodeRecord(e, e, e < hits, 40, "precision", "insert the peg", metrics={"distance_mm": d})
                    for e, d in enumerate(dist)
                ]
                result = EvalResult("precision", env_kwargs, 0, records, checkpoint=str(run / "checkpoints" / "x.ckpt"))
                write_results(result, lc.curve_path(run, step, 1, 0, episodes, env_kwargs))
    return runs["FF"], runs["no FF"], table


@pytest.mark.parametrize("published", ["precision_study_sixth.json", "precision_study.json"])
def test_study_reports_published_iqm_through_analysis(tmp_path: Path, published: str) -> None:
    from fourierpc.analysis import build_report, load_rollout
    from fourierpc.analysis.report import find_rollout_files

    lc = _load("learning_curve")
    ff, noff, table = _fake_runs(tmp_path, lc, FIGURES / published)
    out = tmp_path / "study"
    argv = ["study", "--ff", *map(str, ff), "--noff", *map(str, noff), "--step", str(table["step"])]
    argv += ["--clearances", "2", "4", "8", "16", "--out", str(out), "--json", str(tmp_path / "copy.json")]
    assert lc.main(argv) == 0

    report = json.loads((out / "report.json").read_text())
    assert report["schema"] == "fourierpc.report/1"
    assert report["methods"] == ["PointPatch", "PointPatch+FF"]
    assert report["pairs"] == {"PointPatch+FF": "PointPatch"}
    assert json.loads((tmp_path / "copy.json").read_text()) == report
    for cond in table["conditions"]:
        task = f"clearance {cond['clearance_mm']:g} mm"
        for group, method in (("FF", "PointPatch+FF"), ("no FF", "PointPatch")):
            cell = report["cells"][method][task]
            assert cell["n_seeds"] == 3 and cell["n_episodes"] == 150
            for key in ("iqm", "low", "high"):
                assert cell[key] == pytest.approx(cond[group][key], abs=1e-12), (task, group, key)
        disjoint = cond["FF"]["low"] > cond["no FF"]["high"]
        assert report["cells"]["PointPatch+FF"][task]["bold"] == disjoint
    for name in ("report.md", "report.html", "report_chart.html", "report_tolerance.html"):
        assert (out / name).is_file()

    # `fourierpc report` on the relabelled rollouts gives the same cells
    files = find_rollout_files([out / "rollouts"])
    assert len(files) == 24
    again = build_report([load_rollout(f) for f in files]).to_dict()
    assert again["cells"] == report["cells"]


@pytest.mark.parametrize("script", ["learning_curve.py", "precision_study.py", "token_probe.py"])
def test_study_scripts_help(script: str) -> None:
    done = subprocess.run(
        [sys.executable, str(ROOT / "studies" / script), "--help"], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert "usage:" in done.stdout


def test_study_groups_label_a_factorials_arms(tmp_path: Path) -> None:
    """`--group LABEL RUN ...` reports each arm under its label; the same runs give the same cells."""
    lc = _load("learning_curve")
    ff, noff, table = _fake_runs(tmp_path, lc, FIGURES / "precision_study_sixth.json")
    out = tmp_path / "study"
    argv = ["study", "--group", "cloud FF, proprio FF+FF", *map(str, ff), "--group", "cloud FF, proprio FF"]
    argv += [*map(str, noff), "--step", str(table["step"]), "--clearances", "2", "4", "--out", str(out)]
    assert lc.main(argv) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["methods"] == ["cloud FF, proprio FF", "cloud FF, proprio FF+FF"]
    assert report["pairs"] == {"cloud FF, proprio FF+FF": "cloud FF, proprio FF"}
    for cond in table["conditions"][:2]:
        cell = report["cells"]["cloud FF, proprio FF+FF"][f"clearance {cond['clearance_mm']:g} mm"]
        assert cell["iqm"] == pytest.approx(cond["FF"]["iqm"], abs=1e-12)


def test_train_resumes_an_interrupted_run_from_its_newest_checkpoint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A run folder with step checkpoints gets ``--ckpt_path`` of the newest one at or below --max-steps."""
    lc = _load("learning_curve")
    calls: list[list[str]] = []
    monkeypatch.setattr(lc.subprocess, "call", lambda cmd, env=None: calls.append(cmd) or 0)
    argv = ["train", "--name", "r", "--out", str(tmp_path), "--max-steps", "1000", "--threads", "1"]
    assert lc.main(argv) == 0
    assert not any(arg.startswith("--ckpt_path") for arg in calls[-1])  # a new run starts from scratch
    ckpts = tmp_path / "r" / "checkpoints"
    ckpts.mkdir()
    for step in (500, 1000, 1500):
        (ckpts / f"step{step:06d}.ckpt").write_bytes(b"")
    assert lc.main(argv) == 0
    assert f"--ckpt_path={(ckpts / 'step001000.ckpt').resolve()}" in calls[-1]
    assert lc.main([*argv, "--", "--ckpt_path=last"]) == 0  # the user's own choice wins
    assert [arg for arg in calls[-1] if arg.startswith("--ckpt_path")] == ["--ckpt_path=last"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["study", "--step", "3000"], "at least one --group"),
        (["study", "--group", "a", "r1", "--group", "a", "r2"], "two groups are labelled 'a'"),
        (["study", "--group", "a"], "names no run folder"),
        (["study", "--group", "a", "r1", "--seed", "99990"], "below 100000"),
    ],
)
def test_study_rejects_bad_groups(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    lc = _load("learning_curve")
    with pytest.raises(SystemExit) as exc:
        lc.main(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize(
    ("folder", "arms"),
    [
        (
            "ablations_test",
            dict.fromkeys(["precision.yaml", "proprio token off", "RFF sigma 10", "no VariableJitter"], 3),
        ),
        ("encoders_test", {"PCM+FF": 3, "PCM": 3, "DP3+FF": 3, "DP3": 3}),
    ],
)
def test_committed_rollouts_rebuild_the_published_tables(folder: str, arms: dict[str, int]) -> None:
    """The rollouts kept in ``studies/results/<folder>`` give ``docs/figures/<folder>.json``.

    The figures and the tables of the experiments log's sections on the paper's ablations and on the other
    encoders are the reports of these files; a report rebuilt from them must give the published IQM and
    intervals exactly, and each arm must hold its training seeds (``arms``: label -> seeds) of 50 episodes on
    the test range at the four clearances.
    """
    from fourierpc.analysis import build_report, load_rollout
    from fourierpc.analysis.report import find_rollout_files

    files = find_rollout_files([ROOT / "studies" / "results" / folder])
    assert len(files) == sum(arms.values()) * 4
    docs = [load_rollout(f) for f in files]
    assert {d["seed"] for d in docs} == {5000}
    published = json.loads((FIGURES / f"{folder}.json").read_text())
    rebuilt = build_report(docs, n_boot=published["n_boot"], seed=0).to_dict()
    assert set(rebuilt["cells"]) == set(arms) == set(published["cells"])
    for method, tasks in published["cells"].items():
        assert set(tasks) == {"clearance 2 mm", "clearance 4 mm", "clearance 8 mm", "clearance 16 mm", "Overall"}
        for task, cell in tasks.items():
            got = rebuilt["cells"][method][task]
            n = arms[method]
            assert got["n_seeds"] == n and got["n_episodes"] == 50 * n * (4 if task == "Overall" else 1), (method, task)
            for key in ("iqm", "low", "high"):
                assert got[key] == pytest.approx(cell[key], abs=1e-12), (method, task, key)


def test_token_probe_ridge_recovers_a_linear_signal_and_not_noise() -> None:
    import torch

    tp = _load("token_probe")
    gen = torch.Generator().manual_seed(0)
    x, x_test = torch.randn(400, 12, generator=gen), torch.randn(200, 12, generator=gen)
    w = torch.randn(12, 2, generator=gen)
    noise = lambda n: 0.05 * torch.randn(n, 2, generator=gen)  # noqa: E731
    r2, lam = tp.ridge_r2(x, x @ w + noise(400), x_test, x_test @ w + noise(200))
    assert r2.shape == (2,) and bool((r2 > 0.98).all()) and lam in tp.LAMBDAS
    r2, _ = tp.ridge_r2(x, torch.randn(400, 2, generator=gen), x_test, torch.randn(200, 2, generator=gen))
    assert bool((r2 < 0.1).all())  # features that carry nothing predict nothing on held-out rows
    with pytest.raises(ValueError, match="do not pair up"):
        tp.ridge_r2(x, torch.randn(399, 2), x_test, x_test @ w)
    with pytest.raises(ValueError, match="at least 10"):
        tp.ridge_r2(x[:5], (x @ w)[:5], x_test, x_test @ w)


def test_token_probe_reads_tokens_and_framed_motion_and_the_runs_data(tmp_path: Path, tiny_batch) -> None:
    import torch
    from _tiny import GOALS, TinyEncoder

    from fourierpc.frames import EndEffectorFrame, yaw_quaternion
    from fourierpc.goals import LearnedGoalEmbedding
    from fourierpc.policy import Policy

    tp = _load("token_probe")
    frame = EndEffectorFrame(rotation="yaw", action_dims=[0, 1])
    policy = Policy(
        TinyEncoder(), LearnedGoalEmbedding(list(GOALS), dim=16), action_dim=2, horizon=4, reference_frame=frame,
        embed_dim=32, num_blocks=1, num_heads=2,
    ).eval()  # fmt: skip
    batches = []
    for seed in range(3):
        batch = tiny_batch(num=4, seed=seed)
        pose = torch.cat([torch.rand(4, 3), yaw_quaternion(torch.rand(4) * 2 - 1)], dim=-1)
        batch["obs"].ee_pose = pose
        batches.append(batch)
    tokens, motion = tp.tokens_and_motion(policy, batches, max_frames=10)
    assert tokens.shape == (10, policy.encoder.num_tokens * policy.encoder.token_dim) and motion.shape == (10, 2)
    first = batches[0]
    torch.testing.assert_close(motion[:4], policy.labels(first["actions"].float(), first["obs"]).sum(1))
    assert not torch.allclose(motion[:4], first["actions"].float().sum(1))  # the frame turned the motion
    # a run's data arguments come from its config's extends chain, without augmentation
    run = tmp_path / "run"
    run.mkdir()
    (run / "curve_train.yaml").write_text(
        f"# extends: {ROOT / 'fourierpc/configs/precision_dp3.yaml'}\ntrainer: {{}}\n"
    )
    args = tp.data_args(run)
    assert args["num_demos"] == 500 and args["miss_prob"] == 0.5 and args["env_overrides"] == {"pixel_jitter": 0.5}
    assert "train_transform" not in args and "num_workers" not in args
    with pytest.raises(FileNotFoundError, match="curve_train.yaml"):
        tp.data_args(tmp_path)
