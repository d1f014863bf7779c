import json

import lightning.pytorch as pl
import numpy as np
import pytest
import torch
from torch import nn

from fourierpc import Observation
from fourierpc.analysis.report import (
    baseline_of,
    build_report,
    collect_success,
    find_rollout_files,
    load_rollout,
    training_seed,
)
from fourierpc.analysis.stats import bootstrap
from fourierpc.cli.analysis import iter_samples, load_datamodule
from fourierpc.cli.main import main


def _write_rollout(path, method, checkpoint, outcomes, task="precision", train_seed=None, errors=()):
    doc = {
        "schema": "fourierpc.rollout/1",
        "checkpoint": checkpoint,
        "method": method,
        "env": "precision",
        "env_kwargs": {},
        "seed": 0,
        "episodes": [
            {
                "seed": i,
                "success": bool(s),
                "length": 10,
                "task": task,
                "goal": "g",
                "error": "crash" if i in errors else None,
            }
            for i, s in enumerate(outcomes)
        ],
        "summary": {},
    }
    if train_seed is not None:
        doc["train_seed"] = train_seed
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))
    return path


def _make_results(tmp_path, rates, tasks=("A", "B"), seeds=3, ckpts=2, episodes=30, seed=0):
    rng = np.random.default_rng(seed)
    files = []
    for method, rate in rates.items():
        for s in range(seeds):
            for c in range(ckpts):
                ckpt = f"/runs/{method}/seed{s}/checkpoints/epoch={c}.ckpt"
                for task in tasks:
                    out = rng.random(episodes) < rate
                    name = f"{method}_{s}_{c}_{task}.json".replace("+", "p").replace(" ", "")
                    files.append(_write_rollout(tmp_path / "res" / name, method, ckpt, out, task=task))
    return files


def test_baseline_names():
    assert baseline_of("PointPatch+FF") == "PointPatch"
    assert baseline_of("PointPatch-attn + FF") == "PointPatch-attn"
    assert baseline_of("dp3_ff") == "dp3"
    assert baseline_of("PCM fourier") == "PCM"
    assert baseline_of("PointPatch") is None
    assert baseline_of("stuff") is None
    assert baseline_of("FF") is None


def test_training_seed_rule():
    assert training_seed({"checkpoint": "/r/pp/seed3/checkpoints/last.ckpt"}) == ("run=/r/pp/seed3", "3")
    assert training_seed({"checkpoint": "/r/pp/seed_4/epoch=9.ckpt"}) == ("run=/r/pp/seed_4", "4")
    assert training_seed({"checkpoint": "lightning_logs/version_2/checkpoints/a.ckpt"})[1] == "version_2"
    assert training_seed({"checkpoint": "/x/y.ckpt", "train_seed": 7}) == ("train_seed=7", "7")


def test_collect_groups_by_seed_checkpoint_and_task(tmp_path):
    files = [
        _write_rollout(tmp_path / "a.json", "M", "/r/seed0/e1.ckpt", [1, 0, 1], task="A"),
        _write_rollout(tmp_path / "b.json", "M", "/r/seed0/e2.ckpt", [0, 0], task="A"),
        _write_rollout(tmp_path / "c.json", "M", "/r/seed0/e2.ckpt", [1], task="A"),  # pooled with b
        _write_rollout(tmp_path / "d.json", "M", "/r/seed1/e1.ckpt", [1, 1, 1, 1], task="A", errors=(2,)),
        _write_rollout(tmp_path / "e.json", "M", "/r/seed1/e1.ckpt", [0, 1], task="B"),
    ]
    docs = [load_rollout(f) for f in files]
    success, seeds = collect_success(docs)
    a = success["M"]["A"]
    assert a.shape == (2, 2, 4) and seeds["M"]["A"] == ["0", "1"]
    np.testing.assert_array_equal(a[0, 0, :3], [1, 0, 1])
    np.testing.assert_array_equal(a[0, 1, :3], [0, 0, 1])
    assert np.isnan(a[0, 0, 3]) and np.isnan(a[1, 1]).all()
    np.testing.assert_array_equal(a[1, 0], [1, 1, 0, 1])  # the errored episode counts as a failure
    dropped, _ = collect_success(docs, errors="drop")
    assert dropped["M"]["A"].shape == (2, 2, 3)
    np.testing.assert_array_equal(dropped["M"]["A"][1, 0], [1, 1, 1])
    assert success["M"]["B"].shape == (1, 1, 2)


def test_report_bold_and_values(tmp_path):
    files = _make_results(tmp_path, {"PointPatch": 0.2, "PointPatch+FF": 0.8, "DP3": 0.5, "DP3 + FF": 0.5})
    docs = [load_rollout(f) for f in files]
    rep = build_report(docs, n_boot=2000)
    assert rep.pairs == {"PointPatch+FF": "PointPatch", "DP3 + FF": "DP3"}
    assert rep.methods == ["PointPatch", "PointPatch+FF", "DP3", "DP3 + FF"]
    assert rep.tasks == ["A", "B"]
    for t in ("A", "B", "Overall"):
        assert rep.bold["PointPatch+FF"][t] and not rep.bold["PointPatch"][t]
    assert not rep.bold["DP3 + FF"].get("A") and not rep.bold["DP3"].get("A")
    # a cell equals the bootstrap of its own array
    success, _ = collect_success(docs)
    assert rep.cells["DP3"]["A"] == bootstrap(success["DP3"]["A"], n_boot=2000)
    md = rep.to_markdown()
    r = rep.cells["PointPatch+FF"]["A"]
    assert f"**{100 * r.iqm:.1f} ± {100 * r.half_width:.1f}**" in md
    assert [ln.split(" | ")[0] for ln in md.splitlines() if ln.startswith("| ")] == [
        "| Task",
        "| A",
        "| B",
        "| **Overall**",
    ]
    assert "<b>" in rep.to_html_table()
    fig = rep.figure()
    hatch = {t.name: t.marker.pattern.shape for t in fig.data}
    assert hatch["PointPatch+FF"] == "/" and hatch["PointPatch"] == ""
    colours = {t.name: t.marker.color for t in fig.data}
    assert colours["PointPatch+FF"] == colours["PointPatch"] != colours["DP3"]


def test_report_cli_writes_files(tmp_path, capsys):
    _make_results(tmp_path, {"pp": 0.3, "pp_ff": 0.6}, tasks=("T",), seeds=2, ckpts=1, episodes=20)
    (tmp_path / "res" / "other.json").write_text(json.dumps({"schema": "fourierpc.spectrum/1"}))
    out = tmp_path / "out"
    code = main(["report", str(tmp_path / "res"), "--out", str(out), "--n-boot", "500", "--plotlyjs", "cdn"])
    assert code == 0
    for name in ("report.md", "report.html", "report_chart.html", "report.json"):
        assert (out / name).is_file()
    doc = json.loads((out / "report.json").read_text())
    assert doc["pairs"] == {"pp_ff": "pp"} and set(doc["cells"]["pp"]) == {"T", "Overall"}
    assert "| T |" in capsys.readouterr().out
    assert len(find_rollout_files([tmp_path / "res"])) == 4


def test_report_errors(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"schema": "fourierpc.rollout/1", "method": "m", "checkpoint": "c", "episodes": [{}]}))
    with pytest.raises(ValueError, match=r"bad.json: episodes\[0\]\['success'\]"):
        load_rollout(bad)
    assert main(["report", str(bad)]) == 2
    assert "bad.json" in capsys.readouterr().err
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps({"schema": "x"}))
    with pytest.raises(ValueError, match="key 'schema'"):
        load_rollout(wrong)
    assert main(["report", str(tmp_path / "missing.json")]) == 2


# ----------------------------------------------------------------------------------------------- spectrum CLI
class TinyDataModule:
    """Minimal datamodule: validation batches in fourierpc's batch-dict layout (history 1)."""

    def __init__(self, num_points: int = 64, batch_size: int = 2) -> None:
        self.num_points = num_points
        self.batch_size = batch_size
        self.history = 1

    def prepare_data(self):
        pass

    def setup(self, stage=None):
        gen = torch.Generator().manual_seed(0)
        self.obs = [
            Observation(points=torch.rand(self.batch_size, self.num_points, 3, generator=gen)) for _ in range(3)
        ]

    def val_dataloader(self):
        return _Loader([{"obs": o, "goal": ["g"] * self.batch_size} for o in self.obs])


class _Loader:
    """An iterable of batches, like a DataLoader (a list would mean several loaders to Lightning)."""

    def __init__(self, batches):
        self.batches = batches

    def __iter__(self):
        return iter(self.batches)


class TinyLDM(TinyDataModule, pl.LightningDataModule):
    def __init__(self, num_points: int = 64, batch_size: int = 2) -> None:
        pl.LightningDataModule.__init__(self)
        TinyDataModule.__init__(self, num_points, batch_size)


class TinyPolicy(nn.Module):
    def __init__(self, fourier: bool):
        super().__init__()
        from fourierpc.features import CartesianFeatures, FourierFeatures

        torch.manual_seed(0)
        self.features = FourierFeatures() if fourier else CartesianFeatures()
        self.net = nn.Sequential(nn.Linear(self.features.out_dim, 32), nn.ReLU(), nn.Linear(32, 4))
        self.history = 1

    @torch.inference_mode()
    def predict_action_chunk(self, obs, goal):
        return self.net(self.features(obs.points)).mean(1).view(-1, 2, 2)


def test_load_datamodule_and_iter_samples(tmp_path):
    cfg = tmp_path / "data.yaml"
    cfg.write_text("data:\n  class_path: test_report.TinyLDM\n  init_args:\n    num_points: 32\n")
    dm = load_datamodule(str(cfg))
    assert dm.num_points == 32
    dm.setup()
    samples = list(iter_samples(dm.val_dataloader(), 1, 5))
    assert len(samples) == 5 and samples[0][0].points.shape == (1, 32, 3)
    (tmp_path / "nodata.yaml").write_text("model: {}\n")
    with pytest.raises(ValueError, match="no 'data:' section"):
        load_datamodule(str(tmp_path / "nodata.yaml"))


def test_spectrum_cli_compare(tmp_path, monkeypatch, capsys):
    import fourierpc.cli.analysis as acli

    cfg = tmp_path / "data.yaml"
    cfg.write_text("data:\n  class_path: test_report.TinyLDM\n")
    ckpts = [tmp_path / "ff" / "last.ckpt", tmp_path / "base" / "last.ckpt"]
    for c in ckpts:
        c.parent.mkdir()
        c.write_bytes(b"")
    monkeypatch.setattr(acli, "load_policy", lambda ckpt, device: TinyPolicy(fourier="ff" in ckpt))
    out = tmp_path / "spec"
    argv = ["spectrum", "--ckpt", *map(str, ckpts), "--data", str(cfg), "--frames", "3", "--out", str(out)]
    code = main([*argv, "--compare", "--labels", "FF", "no FF", "--plotlyjs", "cdn"])
    assert code == 0
    doc = json.loads((out / "spectrum.json").read_text())
    ff, base = doc["spectra"]
    assert ff["label"] == "FF" and ff["num_frames"] == 3
    assert ff["fraction_above_one"] > base["fraction_above_one"]
    assert (out / "spectrum.html").is_file()
    assert "energy above 1" in capsys.readouterr().out


def test_spectrum_cli_needs_compare_for_several(tmp_path):
    with pytest.raises(SystemExit):
        main(["spectrum", "--ckpt", "a", "b", "--data", "x.yaml"])


def test_spectrum_cli_sphere(tmp_path):
    out = tmp_path / "s"
    assert (
        main(["spectrum", "--sphere", "--clouds", "2", "--points", "128", "--out", str(out), "--plotlyjs", "cdn"]) == 0
    )
    labels = [s["label"] for s in json.loads((out / "spectrum.json").read_text())["spectra"]]
    assert labels == ["FF", "no FF"]


def test_tasks_are_ordered_by_their_numbers() -> None:
    from fourierpc.analysis.report import build_report

    def doc(task: str, method: str) -> dict:
        eps = [{"episode": i, "seed": i, "success": i % 2 == 0, "length": 5, "task": task} for i in range(4)]
        return {
            "schema": "fourierpc.rollout/1",
            "method": method,
            "checkpoint": f"{method}.ckpt",
            "env": "precision",
            "seed": 0,
            "episodes": eps,
        }

    docs = [doc(f"clearance {c} mm", m) for c in (16, 4, 8) for m in ("PointPatch", "PointPatch+FF")]
    report = build_report(docs, n_boot=200, seed=0)
    assert report.tasks == ["clearance 4 mm", "clearance 8 mm", "clearance 16 mm"]
