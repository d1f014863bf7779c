"""Atomic writes: a process killed while writing leaves the old file (or none), never a torn one; a torn
episode cache found on start is detected and rebuilt, never read."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from fourierpc.data import BaseDataModule, CorruptCacheError, EpisodeCache, EpisodeWriter
from fourierpc.sim.results import EpisodeRecord, EvalResult, read_results, write_results
from reliability._helpers import kill, subprocess_env, tiny_episodes, wait_for, write_cache

# A subprocess that starts one of the project's writers and stalls at a chosen point until it is killed.
# ``commit``: every data byte is written, the process dies just before the final rename.
# ``midway``: (episode cache) the process dies after some episodes were appended.
_DRIVER = r"""
import os, sys, time, pathlib
kind, stage, target, marker = sys.argv[1:5]

def stall():
    pathlib.Path(marker).write_text("stalled")
    time.sleep(300)

if stage == "commit":
    real_replace = os.replace
    def replace(src, dst):
        if os.path.abspath(dst) == os.path.abspath(target):
            stall()
        return real_replace(src, dst)
    os.replace = replace

if kind == "cache":
    from fourierpc.data import EpisodeWriter
    from reliability._helpers import tiny_episodes
    with EpisodeWriter(target, {"source": "new"}) as w:
        for i, ep in enumerate(tiny_episodes(num=4, seed=1)):
            w.add(ep)
            if stage == "midway" and i == 1:
                stall()
elif kind == "results":
    from fourierpc.sim.results import EpisodeRecord, EvalResult, write_results
    eps = [EpisodeRecord(episode=i, seed=i, success=True, length=3, task="t", goal="g") for i in range(500)]
    write_results(EvalResult(env="new", env_kwargs={}, seed=1, episodes=eps), target)
elif kind == "report":
    from fourierpc._io import atomic_write_text
    atomic_write_text(target, "new report\n" * 10000)
"""


def _run_and_kill(kind: str, stage: str, target: Path, tmp_path: Path) -> None:
    marker = tmp_path / f"{kind}-{stage}.stalled"
    cmd = [sys.executable, "-c", _DRIVER, kind, stage, str(target), str(marker)]
    proc = subprocess.Popen(cmd, env=subprocess_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    wait_for(marker, proc, timeout=120)
    assert kill(proc, signal.SIGKILL) == -signal.SIGKILL


def _old_results(path: Path) -> EvalResult:
    eps = [EpisodeRecord(episode=0, seed=0, success=False, length=5, task="t", goal="g")]
    result = EvalResult(env="old", env_kwargs={}, seed=0, episodes=eps)
    write_results(result, path)
    return result


@pytest.mark.slow
@pytest.mark.parametrize(("existing", "stage"), [(True, "midway"), (True, "commit"), (False, "midway")])
def test_killed_cache_writer_leaves_old_cache_or_none(tmp_path: Path, existing: bool, stage: str) -> None:
    target = tmp_path / "cache"
    if existing:
        write_cache(target, {"source": "old"}, num=3)
    _run_and_kill("cache", stage, target, tmp_path)
    if existing and stage == "midway":
        cache = EpisodeCache(target)  # complete, readable, and still the old one
        assert cache.params == {"source": "old"} and cache.num_episodes == 3
        assert cache.frame(2, 0)["points"].shape[1] == 3
    elif existing:
        # A folder cannot be renamed over a non-empty one: between moving the old cache aside and moving the
        # new one in there is no cache at the target (never a torn one); the old one survives beside it.
        assert not target.exists()
        (aside,) = tmp_path.glob(".cache.old-*")
        assert EpisodeCache(aside).params == {"source": "old"}
    else:
        assert not target.exists()
    assert not EpisodeCache.is_valid(target, {"source": "new"})


@pytest.mark.slow
@pytest.mark.parametrize("existing", [True, False])
def test_killed_results_writer_leaves_old_json_or_none(tmp_path: Path, existing: bool) -> None:
    target = tmp_path / "rollouts" / "r.json"
    old = _old_results(target) if existing else None
    _run_and_kill("results", "commit", target, tmp_path)
    if old is None:
        assert not target.exists()
    else:
        assert read_results(target).to_dict() == old.to_dict()


@pytest.mark.slow
def test_killed_report_writer_leaves_old_report(tmp_path: Path) -> None:
    target = tmp_path / "report.md"
    target.write_text("old report\n")
    _run_and_kill("report", "commit", target, tmp_path)
    assert target.read_text() == "old report\n"


def test_failed_write_keeps_old_file_and_leaves_no_temporary(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from fourierpc._io import atomic_write_text

    target = tmp_path / "r.json"
    old = _old_results(target)
    report = tmp_path / "report.md"
    report.write_text("old")

    def boom(src: str, dst: str) -> None:
        raise OSError("disk full (simulated)")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        write_results(EvalResult(env="new", env_kwargs={}, seed=1, episodes=[]), target)
    with pytest.raises(OSError, match="disk full"):
        atomic_write_text(report, "new")
    monkeypatch.undo()
    assert read_results(target).to_dict() == old.to_dict()
    assert report.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json", "report.md"]


def test_exception_inside_cache_writer_keeps_old_cache(tmp_path: Path) -> None:
    target = write_cache(tmp_path / "cache", {"source": "old"}, num=2)
    bad = tiny_episodes(num=1)[0]
    bad.actions = bad.actions[:, :1]  # a different action size than episode 0: refused at the end
    with pytest.raises(ValueError, match="every episode of a cache must agree"):
        with EpisodeWriter(target, {"source": "new"}) as w:
            w.add(tiny_episodes(num=1)[0])
            w.add(bad)
    assert EpisodeCache(target).params == {"source": "old"}
    assert [p.name for p in tmp_path.iterdir()] == ["cache"]  # the temporary folder is gone


# ------------------------------------------------------------------------------------- torn caches
class _Source(BaseDataModule):
    """A source datamodule that counts how often it builds its cache."""

    builds = 0

    def cache_params(self) -> dict:
        return {"source": "reliability", "version": 1}

    def build_cache(self, writer: EpisodeWriter) -> None:
        type(self).builds += 1
        for ep in tiny_episodes(num=3):
            writer.add(ep)


def _tear_manifest(path: Path) -> None:
    (path / "manifest.json").unlink()


def _tear_data(path: Path) -> None:
    data = path / "episodes.h5"
    with data.open("r+b") as f:
        f.truncate(data.stat().st_size // 2)


def _tear_manifest_json(path: Path) -> None:
    text = (path / "manifest.json").read_text()
    (path / "manifest.json").write_text(text[: len(text) // 2])


@pytest.mark.parametrize("tear", [_tear_manifest, _tear_data, _tear_manifest_json])
def test_torn_cache_is_detected_and_rebuilt(tmp_path: Path, tear) -> None:  # noqa: ANN001
    _Source.builds = 0
    dm = _Source(str(tmp_path / "cache"), horizon=2, batch_size=2, num_workers=0)
    dm.prepare_data()
    assert _Source.builds == 1
    dm.prepare_data()
    assert _Source.builds == 1  # a complete cache with the same stamp is reused
    tear(tmp_path / "cache")
    with pytest.raises(CorruptCacheError, match="torn|unreadable|missing"):
        EpisodeCache(tmp_path / "cache")
    assert not EpisodeCache.is_valid(tmp_path / "cache")
    fresh = _Source(str(tmp_path / "cache"), horizon=2, batch_size=2, num_workers=0)
    fresh.prepare_data()
    assert _Source.builds == 2
    fresh.setup("fit")
    batch = next(iter(fresh.train_dataloader()))
    assert batch["actions"].shape[1:] == (2, 2)


def test_setup_on_torn_cache_refuses_to_read(tmp_path: Path) -> None:
    write_cache(tmp_path / "cache")
    _tear_data(tmp_path / "cache")
    dm = BaseDataModule(str(tmp_path / "cache"), num_workers=0)
    with pytest.raises(CorruptCacheError, match="differs from the .* bytes in the manifest"):
        dm.setup("fit")
    with pytest.raises(FileNotFoundError, match="no valid episode cache .* no source to build one"):
        dm.prepare_data()  # the base class has no source to rebuild from: a clear error, not a read


def test_same_size_garbage_data_file_is_an_error_not_garbage(tmp_path: Path) -> None:
    path = write_cache(tmp_path / "cache")
    data = path / "episodes.h5"
    data.write_bytes(np.random.default_rng(0).bytes(data.stat().st_size))
    cache = EpisodeCache(path)  # the manifest alone looks complete
    with pytest.raises(CorruptCacheError, match="cannot open cache data file"):
        cache.frame(0, 0)


def test_cache_files_hold_no_pickle(tmp_path: Path) -> None:
    path = write_cache(tmp_path / "cache")
    assert sorted(p.name for p in path.iterdir()) == ["episodes.h5", "manifest.json"]
    json.loads((path / "manifest.json").read_text())  # plain JSON
    dtypes = []
    with h5py.File(path / "episodes.h5", "r") as f:
        f.visititems(lambda name, obj: dtypes.append((name, obj.dtype)) if isinstance(obj, h5py.Dataset) else None)
    assert dtypes and all(dt.kind in "iuf" for _, dt in dtypes), dtypes  # numbers only: no object/opaque data


def test_one_atomic_helper_for_files_and_folders(tmp_path: Path) -> None:
    from fourierpc._io import atomic_folder, atomic_path, atomic_write_text

    target = tmp_path / "sub" / "out.h5"
    with pytest.raises(RuntimeError, match="boom"), atomic_path(target) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("boom")
    assert not target.exists() and list(target.parent.iterdir()) == []  # no temporary left behind
    with atomic_path(target) as tmp:
        tmp.write_bytes(b"whole")
    assert target.read_bytes() == b"whole"
    atomic_write_text(target, "text")
    assert target.read_text() == "text" and [p.name for p in target.parent.iterdir()] == ["out.h5"]
    folder = tmp_path / "rec"
    with atomic_folder(folder) as tmp:
        (tmp / "a").write_text("1")
    with pytest.raises(FileExistsError, match="already exists"), atomic_folder(folder):
        pass
    with pytest.raises(KeyboardInterrupt), atomic_folder(folder, overwrite=True) as tmp:
        (tmp / "b").write_text("2")
        raise KeyboardInterrupt
    assert [p.name for p in folder.iterdir()] == ["a"]  # the old folder survives an interrupted overwrite
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec", "sub"]
    with atomic_folder(folder, overwrite=True) as tmp:
        (tmp / "b").write_text("2")
    assert [p.name for p in folder.iterdir()] == ["b"]
