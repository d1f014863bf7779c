from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from fourierpc.data import CorruptCacheError, Episode, EpisodeCache, EpisodeWriter
from fourierpc.data.episode import POINT_SCALE


def make_episode(rng: np.random.Generator, t: int = 5, a: int = 3, p: int = 2, images: bool = True, goal: str = "g"):
    sizes = rng.integers(50, 200, size=t)
    return Episode(
        points=[rng.uniform(-1.5, 1.5, size=(n, 3)).astype(np.float32) for n in sizes],
        actions=rng.normal(size=(t, a)).astype(np.float32),
        proprio=rng.normal(size=(t, p)).astype(np.float32),
        rgb=rng.integers(0, 256, size=(t, 2, 8, 6, 3), dtype=np.uint8) if images else None,
        point_maps=rng.uniform(-2, 2, size=(t, 2, 8, 6, 3)).astype(np.float32) if images else None,
        target=rng.normal(size=(t, 4)).astype(np.float32),
        goal=goal,
        task="task-" + goal,
        meta={"seed": int(rng.integers(1000)), "tuple": (1, 2)},
    )


def write(path: Path, episodes: list[Episode], params: dict | None = None) -> None:
    with EpisodeWriter(path, params or {"voxel": 0.01}) as w:
        for ep in episodes:
            w.add(ep)


def test_roundtrip_matches_input(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    eps = [make_episode(rng, t=4, goal="a"), make_episode(rng, t=6, goal="b")]
    write(tmp_path / "c", eps, {"voxel": 0.01, "crop": (0, 1)})
    cache = EpisodeCache(tmp_path / "c")
    assert cache.num_episodes == 2
    assert cache.episode_lengths == [4, 6]
    assert cache.num_frames == 10
    assert cache.params == {"voxel": 0.01, "crop": [0, 1]}
    assert cache.goals == ["a", "b"] and cache.tasks == ["task-a", "task-b"]
    assert (cache.action_dim, cache.proprio_dim, cache.target_dim) == (3, 2, 4)
    assert cache.episode(1) == {
        "goal": "b",
        "task": "task-b",
        "meta": {"seed": eps[1].meta["seed"], "tuple": [1, 2]},
        "length": 6,
    }
    for i, ep in enumerate(eps):
        np.testing.assert_array_equal(cache.actions(i), ep.actions)
        np.testing.assert_array_equal(cache.proprio(i), ep.proprio)
        assert cache.num_points(i) == [len(p) for p in ep.points]
        for t in range(ep.length):
            f = cache.frame(i, t)
            assert f["points"].dtype == np.float32 and f["points"].shape == ep.points[t].shape
            # 0.1 mm quantisation: at most half a step (plus float32 rounding)
            assert np.abs(f["points"] - ep.points[t]).max() <= POINT_SCALE / 2 + 1e-6
            np.testing.assert_array_equal(f["rgb"], ep.rgb[t])
            assert np.abs(f["point_maps"] - ep.point_maps[t]).max() <= POINT_SCALE / 2 + 1e-6
            np.testing.assert_array_equal(f["target"], ep.target[t])
            np.testing.assert_array_equal(f["proprio"], ep.proprio[t])


def test_optional_fields_absent(tmp_path: Path) -> None:
    ep = Episode(points=[np.ones((3, 3), np.float32)] * 2, actions=np.zeros((2, 1), np.float32))
    write(tmp_path / "c", [ep])
    cache = EpisodeCache(tmp_path / "c")
    f = cache.frame(0, 1)
    assert f["proprio"] is None and f["rgb"] is None and f["point_maps"] is None and f["target"] is None
    assert cache.proprio_dim == 0 and cache.target_dim == 0 and cache.proprio(0) is None
    with pytest.raises(IndexError, match="frame 2 out of range"):
        cache.frame(0, 2)
    with pytest.raises(IndexError, match="episode 1 out of range"):
        cache.frame(1, 0)


def test_compact_and_compressed(tmp_path: Path) -> None:
    # a smooth (realistic) cloud compresses: int32 steps of 0.1 mm with byte shuffling take less than raw int16
    t, n = 10, 20000
    grid = np.stack(np.meshgrid(np.linspace(0, 0.5, 200), np.linspace(0, 0.5, 100), [0.8]), -1).reshape(-1, 3)
    ep = Episode(points=[grid.astype(np.float32)] * t, actions=np.zeros((t, 2), np.float32))
    write(tmp_path / "c", [ep])
    size = os.path.getsize(tmp_path / "c" / "episodes.h5")
    assert size < t * n * 3 * 2  # smaller than raw int16, let alone float32


def test_out_of_range_point_errors_with_episode_and_frame(tmp_path: Path) -> None:
    pts = [np.zeros((4, 3), np.float32), np.array([[0, 0, 3.5e5]], np.float32)]
    ep = Episode(points=pts, actions=np.zeros((2, 1), np.float32))
    with pytest.raises(ValueError, match=r"episode 0 .*frame 1.*'points'.*outside"):
        write(tmp_path / "c", [ep])
    assert not (tmp_path / "c").exists()


@pytest.mark.parametrize(
    ("change", "pattern"),
    [
        ({"actions": np.zeros((3,), np.float32)}, "'actions' must have shape"),
        ({"points": [np.zeros((4, 3), np.float32)]}, "'points' has 1 frames but 'actions' has 2"),
        ({"points": [np.zeros((4, 2), np.float32)] * 2}, r"frame 0: key 'points' must have shape \(N, 3\)"),
        ({"points": [np.zeros((4, 3), np.float32), np.zeros((0, 3), np.float32)]}, "frame 1: key 'points' is an empty"),
        ({"proprio": np.zeros((3, 2), np.float32)}, "key 'proprio'"),
        ({"rgb": np.zeros((2, 1, 4, 4, 3), np.float32)}, "'rgb' must be uint8"),
        ({"actions": np.array([[0.0], [np.nan]], np.float32)}, "'actions' holds NaN"),
    ],
)
def test_malformed_episode_names_key(tmp_path: Path, change: dict, pattern: str) -> None:
    kwargs = {"points": [np.zeros((4, 3), np.float32)] * 2, "actions": np.zeros((2, 1), np.float32)}
    kwargs.update(change)
    with pytest.raises(ValueError, match=pattern):
        write(tmp_path / "c", [Episode(**kwargs)])
    assert list(tmp_path.iterdir()) == []


def test_inconsistent_episodes_rejected(tmp_path: Path) -> None:
    a = Episode(points=[np.zeros((4, 3), np.float32)], actions=np.zeros((1, 2), np.float32))
    b = Episode(points=[np.zeros((4, 3), np.float32)], actions=np.zeros((1, 3), np.float32))
    with pytest.raises(ValueError, match="episode 1 has action_dim=3 but episode 0 has 2"):
        write(tmp_path / "c", [a, b])
    assert list(tmp_path.iterdir()) == []


def test_exception_leaves_no_cache_and_keeps_old(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    path = tmp_path / "c"
    with pytest.raises(KeyboardInterrupt):
        with EpisodeWriter(path, {"v": 1}) as w:
            w.add(make_episode(rng))
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []  # no cache, no temp folder
    write(path, [make_episode(rng, t=3)], {"v": 1})
    with pytest.raises(RuntimeError, match="boom"):
        with EpisodeWriter(path, {"v": 2}) as w:
            w.add(make_episode(rng, t=7))
            raise RuntimeError("boom")
    assert [p.name for p in tmp_path.iterdir()] == ["c"]
    cache = EpisodeCache(path)
    assert cache.params == {"v": 1} and cache.episode_lengths == [3]
    # a successful write replaces it
    write(path, [make_episode(rng, t=7)], {"v": 2})
    assert EpisodeCache(path).params == {"v": 2} and EpisodeCache(path).episode_lengths == [7]
    assert [p.name for p in tmp_path.iterdir()] == ["c"]


def test_empty_writer_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no episodes"):
        with EpisodeWriter(tmp_path / "c", {}):
            pass
    assert list(tmp_path.iterdir()) == []


def test_torn_and_stale_detection(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    path = tmp_path / "c"
    assert not EpisodeCache.is_valid(path)
    with pytest.raises(CorruptCacheError, match="no such folder"):
        EpisodeCache(path)
    write(path, [make_episode(rng)], {"voxel": 0.01, "crop": (0.0, 1.0)})
    assert EpisodeCache.is_valid(path)
    assert EpisodeCache.is_valid(path, {"crop": [0.0, 1.0], "voxel": 0.01})  # tuple/list and key order
    assert not EpisodeCache.is_valid(path, {"voxel": 0.02, "crop": (0.0, 1.0)})
    # truncated data file: size mismatch
    data = path / "episodes.h5"
    blob = data.read_bytes()
    data.write_bytes(blob[: len(blob) // 2])
    assert not EpisodeCache.is_valid(path)
    with pytest.raises(CorruptCacheError, match=r"episodes\.h5: size .* differs"):
        EpisodeCache(path)
    data.write_bytes(blob)
    assert EpisodeCache.is_valid(path)
    # missing manifest (torn write)
    manifest = path / "manifest.json"
    text = manifest.read_text()
    manifest.unlink()
    with pytest.raises(CorruptCacheError, match=f"{path}.*manifest.json is missing"):
        EpisodeCache(path)
    manifest.write_text("{not json")
    with pytest.raises(CorruptCacheError, match="unreadable manifest"):
        EpisodeCache(path)
    manifest.write_text(json.dumps({**json.loads(text), "format": "other"}))
    with pytest.raises(CorruptCacheError, match="format 'other'"):
        EpisodeCache(path)


def test_no_pickle_in_cache(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    write(tmp_path / "c", [make_episode(rng)])
    names = sorted(p.name for p in (tmp_path / "c").iterdir())
    assert names == ["episodes.h5", "manifest.json"]
    json.loads((tmp_path / "c" / "manifest.json").read_text())
    import h5py

    with h5py.File(tmp_path / "c" / "episodes.h5", "r") as f:
        kinds = set()
        f.visititems(lambda _, obj: kinds.add(obj.dtype.kind) if isinstance(obj, h5py.Dataset) else None)
    assert kinds <= {"i", "u", "f"}  # plain numeric arrays only (no object / opaque data)


def test_points_far_from_the_origin_round_trip_within_a_tenth_of_a_millimetre(tmp_path: Path) -> None:
    """Format v2 stores int32 steps: a kitchen-sized scene (points past +-3.2767 m, the old int16 limit) is
    neither cropped nor coarsened, and the manifest records the extents."""
    rng = np.random.default_rng(0)
    pts = (rng.uniform(-1.0, 1.0, (500, 3)) * np.array([7.5, 4.2, 1.3]) + np.array([2.0, -1.0, 1.0])).astype(np.float64)
    pts[0] = [-5.5, 5.1234, 3.3001]
    ep = Episode(points=[pts.astype(np.float32)], actions=np.zeros((1, 2), np.float32))
    write(tmp_path / "c", [ep])
    cache = EpisodeCache(tmp_path / "c")
    back = cache.frame(0, 0)["points"]
    assert back.shape == pts.shape
    assert np.abs(back.astype(np.float64) - pts.astype(np.float32)).max() <= 0.5e-4 + 1e-6
    lo, hi = cache.extent()
    np.testing.assert_allclose(lo, pts.astype(np.float32).min(0), atol=1e-4)
    np.testing.assert_allclose(hi, pts.astype(np.float32).max(0), atol=1e-4)
    assert hi[0] > 3.3 and lo[0] < -3.3


def test_a_cache_of_the_old_format_is_rebuilt_with_a_message(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    import logging

    from fourierpc.data.base import BaseDataModule

    class _Source(BaseDataModule):
        built = 0

        def cache_params(self) -> dict:
            return {"source": "old-format-test"}

        def build_cache(self, writer: EpisodeWriter) -> None:
            type(self).built += 1
            writer.add(Episode(points=[np.full((3, 3), 5.0, np.float32)], actions=np.zeros((1, 2), np.float32)))

    root = tmp_path / "cache"
    dm = _Source(str(root), num_workers=0)
    dm.prepare_data()
    assert _Source.built == 1
    manifest = json.loads((root / "manifest.json").read_text())
    manifest["format"] = "fourierpc-cache-v1"  # what an older fourierpc wrote (int16 points)
    (root / "manifest.json").write_text(json.dumps(manifest))
    assert "format 'fourierpc-cache-v1' is not 'fourierpc-cache-v2'" in EpisodeCache.invalid_reason(root)
    with pytest.raises(CorruptCacheError, match="fourierpc-cache-v1"):
        EpisodeCache(root)  # never read with the new layout
    with caplog.at_level(logging.INFO):
        dm.prepare_data()
    assert _Source.built == 2
    assert "Rebuilding the episode cache" in caplog.text and "fourierpc-cache-v1" in caplog.text
    assert np.allclose(EpisodeCache(root).frame(0, 0)["points"], 5.0)
    dm.prepare_data()  # valid now: not rebuilt again
    assert _Source.built == 2


@pytest.mark.parametrize("images", [False, True])
def test_held_episodes_read_the_same_as_disk_within_the_budget(tmp_path: Path, images: bool) -> None:
    import pickle

    rng = np.random.default_rng(3)
    eps = [make_episode(rng, t=5, images=images) for _ in range(4)]
    write(tmp_path / "c", eps)
    disk = EpisodeCache(tmp_path / "c")
    one_episode_mb = max(sum(disk.num_points(i)) for i in range(4)) * 12 / 1e6 + 1e-4
    held = EpisodeCache(tmp_path / "c", memory_mb=2.5 * one_episode_mb)  # room for two episodes
    for _ in range(2):  # the second pass reads what the first one held
        for i in range(4):
            for t in range(5):
                a, b = disk.frame(i, t), held.frame(i, t)
                for key in ("points", "proprio", "target", "rgb", "point_maps"):
                    if a[key] is None:
                        assert b[key] is None
                    else:
                        np.testing.assert_array_equal(a[key], b[key])
    assert 0 in held._held and len(held._held) < 4 and held._held_bytes <= held.memory_mb * 1e6 + 1
    clone = pickle.loads(pickle.dumps(held))  # a spawned DataLoader worker starts empty
    assert clone._held == {} and clone.memory_mb == held.memory_mb
    np.testing.assert_array_equal(clone.frame(3, 4)["points"], disk.frame(3, 4)["points"])
