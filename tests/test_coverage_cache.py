"""The on-disk ground-truth cache: hits give the built voxels, any input change misses, a
damaged file is rebuilt, WOLF_NO_CACHE turns it off."""

import numpy as np

from wolf_sim import coverage_cache
from wolf_sim.coverage import ground_truths
from wolf_sim.coverage_cache import cache_dir, cached_ground_truths
from wolf_sim.world import box_room_scene, compose_model


def _room():
    scene = box_room_scene()
    model = compose_model(scene)
    return scene, model


def _same(a, b):
    assert a.keys() == b.keys()
    for v in a:
        np.testing.assert_array_equal(a[v].keys, b[v].keys)
        assert a[v].shape == b[v].shape and a[v].voxel == b[v].voxel
        np.testing.assert_array_equal(a[v].box_min, b[v].box_min)


def test_hit_returns_the_built_ground_truth(tmp_path, monkeypatch):
    monkeypatch.setenv("WOLF_CACHE_DIR", str(tmp_path))
    scene, model = _room()
    args = (model, scene.box_min, scene.box_max, (0.1, 0.2))
    built = ground_truths(*args, reachable_from=scene.start[:3])
    first = cached_ground_truths(*args, reachable_from=scene.start[:3])
    files = list((tmp_path / "coverage").glob("*.npz"))
    assert len(files) == 1
    calls = []
    monkeypatch.setattr(coverage_cache, "ground_truths", lambda *a, **k: calls.append(a))
    second = cached_ground_truths(*args, reachable_from=scene.start[:3])
    assert calls == []  # served from the file
    _same(built, first)
    _same(built, second)
    assert not second[0.1].keys.flags.writeable


def test_changed_inputs_miss(tmp_path, monkeypatch):
    monkeypatch.setenv("WOLF_CACHE_DIR", str(tmp_path))
    scene, model = _room()
    cached_ground_truths(model, scene.box_min, scene.box_max, reachable_from=scene.start[:3])
    smaller = cached_ground_truths(
        model, scene.box_min, scene.box_max - 0.5, reachable_from=scene.start[:3]
    )
    _same(
        smaller,
        ground_truths(model, scene.box_min, scene.box_max - 0.5, reachable_from=scene.start[:3]),
    )
    model.geom_size[0] *= 1.1  # a moved wall is another scene
    cached_ground_truths(model, scene.box_min, scene.box_max, reachable_from=scene.start[:3])
    assert len(list((tmp_path / "coverage").glob("*.npz"))) == 3


def test_damaged_file_is_rebuilt_and_cache_can_be_off(tmp_path, monkeypatch):
    monkeypatch.setenv("WOLF_CACHE_DIR", str(tmp_path))
    scene, model = _room()
    args = (model, scene.box_min, scene.box_max)
    good = cached_ground_truths(*args)
    (path,) = (tmp_path / "coverage").glob("*.npz")
    path.write_bytes(b"not an npz")
    _same(cached_ground_truths(*args), good)
    with np.load(path) as z:  # and the damaged file was replaced
        assert "keys_0" in z
    monkeypatch.setenv("WOLF_NO_CACHE", "1")
    assert cache_dir() is None
    path.unlink()
    _same(cached_ground_truths(*args), good)
    assert not path.exists()
