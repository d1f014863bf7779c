"""Continuous precision metrics: env info, evaluation records, JSON, tables, tolerance curves, reports."""

from __future__ import annotations

import json
import math

import numpy as np
import torch

from fourierpc.analysis.report import build_report, load_rollout, write_report
from fourierpc.analysis.tolerance import collect_metric, distance_metric, tolerance_curves
from fourierpc.encoders import NoObservation
from fourierpc.integrations.precision import PegState, PrecisionEnv
from fourierpc.sim.evaluate import evaluate
from fourierpc.sim.results import EpisodeRecord, EvalResult, format_summary_table, read_results, write_results
from fourierpc.types import Observation


def test_precision_errors_are_zero_at_the_slot_and_measured_off_it() -> None:
    env = PrecisionEnv(seed=0)
    env.reset(seed=5)
    scene = env.scene
    gx, gy = scene.slot_world(scene.goal_index)
    # Aligned and centred, one quarter turn away (four-fold symmetry): both errors vanish.
    env.state = PegState(gx, gy, 0.08, scene.fixture_yaw + math.pi / 2)
    err = env.precision_errors()
    assert err["distance_mm"] < 1e-6 and err["yaw_error_deg"] < 1e-6
    # 3 mm and 4 mm off, 10 degrees turned: 5 mm and 10 degrees.
    env.state = PegState(gx + 0.003, gy - 0.004, 0.08, scene.fixture_yaw - math.radians(10))
    err = env.precision_errors()
    assert abs(err["distance_mm"] - 5.0) < 1e-6
    assert abs(err["yaw_error_deg"] - 10.0) < 1e-6
    # The modulo-90 wrap: 80 degrees off is 10 degrees off.
    env.state = PegState(gx, gy, 0.08, scene.fixture_yaw + math.radians(80))
    assert abs(env.precision_errors()["yaw_error_deg"] - 10.0) < 1e-6
    _, _, _, _, info = env.step(np.zeros(4))
    assert set(info["metrics"]) == {"distance_mm", "yaw_error_deg"}


class _Still:
    """A policy that never moves."""

    def reset(self, seed: int | None = None) -> None:
        pass

    def select_action(self, obs: Observation, goal: list[str]) -> torch.Tensor:
        return torch.zeros(obs.batch_size, 4)


def test_evaluate_records_last_step_metrics_and_json_round_trip(tmp_path) -> None:
    result = evaluate(_Still(), "precision", episodes=3, seed=7, progress=False, max_steps=3)
    env = PrecisionEnv()
    for rec in result.episodes:
        env.reset(seed=rec.seed)
        for _ in range(3):
            env.step(np.zeros(4))
        # A policy that never moves ends where it started: the record holds the last step's errors.
        assert rec.metrics == env.precision_errors()
    path = write_results(result, tmp_path / "r.json")
    again = read_results(path)
    assert [r.metrics for r in again.episodes] == [r.metrics for r in result.episodes]
    task = result.summary["tasks"]["precision"]
    dists = [r.metrics["distance_mm"] for r in result.episodes]
    assert task["median_metrics"]["distance_mm"] == float(np.median(dists))
    table = format_summary_table([result])
    assert "median distance_mm" in table and "median yaw_error_deg" in table
    assert f"{np.median(dists):.1f}" in table


def test_records_without_metrics_keep_the_old_table() -> None:
    rec = EpisodeRecord(0, 0, True, 5, "t", "g")
    table = format_summary_table([EvalResult("e", {}, 0, [rec])])
    assert "median" not in table
    assert EpisodeRecord.from_dict({**rec.to_dict()}).metrics == {}


def test_tolerance_curves_against_hand_count() -> None:
    values = {"A": {"t": np.array([0.0, 1.0, 2.5, 10.0, 31.0])}}
    curve = tolerance_curves(values, [0.0, 1.0, 2.0, 3.0, 30.0])["A"]["t"]
    np.testing.assert_allclose(curve, [0.2, 0.4, 0.4, 0.6, 0.8])


def _doc(method: str, run: str, dists: list[float]) -> dict:
    eps = [
        EpisodeRecord(i, i, d < 2.0, 10, "precision", "g", metrics={"distance_mm": d, "yaw_error_deg": 1.0})
        for i, d in enumerate(dists)
    ]
    return EvalResult("precision", {}, 0, eps, checkpoint=f"/runs/{run}/checkpoints/last.ckpt", method=method).to_dict()


def test_report_has_tolerance_curves_and_median_table(tmp_path) -> None:
    files = []
    for method, run, d in [("PointPatch", "a", [1.0, 5.0, 9.0, 20.0]), ("PointPatch+FF", "b", [0.5, 1.0, 1.5, 3.0])]:
        p = tmp_path / f"{run}.json"
        p.write_text(json.dumps(_doc(method, run, d)))
        files.append(p)
    docs = [load_rollout(p) for p in files]
    assert distance_metric(docs) == "distance_mm"
    vals = collect_metric(docs, "distance_mm")
    np.testing.assert_allclose(vals["PointPatch+FF"]["precision"], [0.5, 1.0, 1.5, 3.0])
    report = build_report(docs, n_boot=200)
    md = report.to_markdown()
    assert "Median final distance_mm" in md
    assert "7.0 [4.0, 11.8]" in md  # median and quartiles of 1, 5, 9, 20
    paths = write_report(report, tmp_path / "out", include_plotlyjs="cdn")
    assert paths["tolerance"].exists()
    html = paths["tolerance"].read_text()
    assert "PointPatch+FF" in html and "fraction of episodes within d" in html


def test_no_observation_encoder_ignores_the_cloud() -> None:
    enc = NoObservation(token_dim=8, num_tokens=2)
    a = enc(Observation(points=torch.randn(3, 10, 3)))
    b = enc(Observation(points=torch.randn(3, 50, 3)))
    assert a.shape == (3, 2, 8) and torch.equal(a, b)
    a.sum().backward()
    assert enc.tokens.grad is not None


def test_oracle_env_and_data_observe_the_goal_slot(tmp_path) -> None:
    from fourierpc.integrations.precision.datamodule import PrecisionDataModule

    dm = PrecisionDataModule(num_demos=3, cache_dir=str(tmp_path / "c"), progress=False, observe_target=True,
                             num_workers=0, batch_size=4)  # fmt: skip
    plain = PrecisionDataModule(num_demos=3, cache_dir=str(tmp_path / "c"), progress=False)
    assert dm.target_dim == 3 and plain.target_dim == 0
    assert dm.cache_params() == plain.cache_params()  # one cache serves both
    dm.prepare_data()
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    assert batch["obs"].target.shape == (4, 3)
    env = dm.make_eval_env()
    obs = env.reset(seed=1)
    np.testing.assert_allclose(obs.target[0].numpy(), env.scene.goal_target())
    assert PrecisionEnv().reset(seed=1).target is None
