"""Safety: checkpoints and caches load without executing code (``weights_only=True``, no pickle in caches), a
checkpoint cannot make the loader build arbitrary classes, and nothing touches the network at run time."""

from __future__ import annotations

import json
import pickle
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from fourierpc.data import BaseDataModule, EpisodeCache
from fourierpc.policy import load
from reliability._helpers import fit_config, subprocess_env, write_cache


class _Payload:
    """Pickles into a call that creates a marker file when (and only when) it is unpickled."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # noqa: ANN204
        return (Path.touch, (self.marker,))


def test_malicious_pickle_in_a_checkpoint_is_refused_and_not_run(tmp_path: Path) -> None:
    marker = tmp_path / "code-ran"
    path = tmp_path / "evil.ckpt"
    torch.save({"hyper_parameters": {"encoder": _Payload(marker)}, "state_dict": {}}, path)
    with pytest.raises(ValueError, match="holds pickled Python objects that weights_only=True refuses"):
        load(path)
    assert not marker.exists()


def test_checkpoint_cannot_build_arbitrary_classes(tmp_path: Path) -> None:
    for target in ("subprocess.Popen", "os.system", "builtins.eval"):
        ckpt = {"hyper_parameters": {"encoder": {"class_path": target, "init_args": {"args": ["true"]}}},
                "state_dict": {}}  # fmt: skip
        with pytest.raises(TypeError, match="not a torch.nn.Module subclass; refusing to build it"):
            load(ckpt)


def test_cache_reading_never_unpickles(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    write_cache(tmp_path / "cache")

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("pickle used while reading a cache")

    monkeypatch.setattr(pickle, "loads", refuse)
    monkeypatch.setattr(pickle, "load", refuse)
    monkeypatch.setattr(pickle, "Unpickler", refuse)
    monkeypatch.setattr(torch, "load", refuse)
    cache = EpisodeCache(tmp_path / "cache")
    assert cache.frame(0, 0)["points"].shape[1] == 3
    dm = BaseDataModule(str(tmp_path / "cache"), horizon=2, batch_size=3, num_workers=0)
    dm.prepare_data()
    dm.setup("fit")
    assert next(iter(dm.train_dataloader()))["actions"].shape == (3, 2, 2)


# Run in a fresh interpreter: the socket layer is replaced before anything is imported (and HF_HUB_OFFLINE is
# unset), then a training run with the default goal encoder, checkpoint loading and inference take place.
_NO_NETWORK = r"""
import json, os, socket, sys
os.environ.pop("HF_HUB_OFFLINE", None)
attempts = []
def refuse(*args, **kwargs):
    attempts.append(repr(args)[:200])
    raise OSError("network access refused by the test")
socket.socket.connect = refuse
socket.socket.connect_ex = refuse
socket.create_connection = refuse
socket.getaddrinfo = refuse

import torch
from fourierpc.cli.main import main
from fourierpc.data import BaseDataModule
from fourierpc.policy import load

config, ckpt, cache = sys.argv[1:4]
main(["fit", "--config", config, "--trainer.max_steps=2"])
raw = torch.load(ckpt, weights_only=True)
policy = load(ckpt)
dm = BaseDataModule(cache, horizon=4, batch_size=2, num_workers=0)
dm.setup("fit")
batch = next(iter(dm.val_dataloader()))
chunk = policy.predict_action_chunk(batch["obs"], batch["goal"], generator=torch.Generator().manual_seed(0))
print(json.dumps({"attempts": attempts, "chunk": list(chunk.shape), "goal_encoder": type(policy.goal_encoder).__name__,
                  "keys": sorted(raw)}))
"""


@pytest.mark.slow
def test_training_and_loading_need_no_network_and_checkpoints_load_weights_only(tmp_path: Path) -> None:
    write_cache(tmp_path / "cache")
    config = json.loads(fit_config(tmp_path, max_steps=2, every=2).read_text())
    del config["model"]["init_args"]["goal_encoder"]  # the default: the packaged sentence encoder
    path = tmp_path / "fit.yaml"
    path.write_text(json.dumps(config))
    ckpt = tmp_path / "run" / "checkpoints" / "last.ckpt"
    cmd = [sys.executable, "-c", _NO_NETWORK, str(path), str(ckpt), str(tmp_path / "cache")]
    proc = subprocess.run(cmd, env=subprocess_env(), capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stderr[-6000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["attempts"] == []
    assert report["chunk"] == [2, 4, 2]
    assert report["goal_encoder"] == "SentenceGoalEncoder"
    assert "optimizer_states" in report["keys"] and "callbacks" in report["keys"]


def test_pretrained_weights_in_offline_mode_fail_fast_without_network(monkeypatch: pytest.MonkeyPatch) -> None:
    import socket

    from fourierpc.encoders import RGB
    from fourierpc.goals import CLIPGoalEncoder

    assert __import__("os").environ.get("HF_HUB_OFFLINE") == "1"  # set by tests/conftest.py
    attempts: list[object] = []

    def refuse(*args: object, **kwargs: object) -> None:
        attempts.append(args)
        raise OSError("network access refused by the test")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)
    with pytest.raises(Exception, match="cannot find the requested files in the local cache"):
        RGB(pretrained=True, backbone="test_resnet")
    with pytest.raises(RuntimeError, match="Without internet access the weights cannot be downloaded"):
        CLIPGoalEncoder(pretrained="openai")(["open the drawer"])
    assert attempts == []
    assert RGB(pretrained=False, backbone="test_resnet", token_dim=8).token_dim == 8  # random init: offline
