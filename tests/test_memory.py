"""Experience memory: FIFO capacity, merge order, exact .npz round-trips, clear file errors."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import sct_core.memory as memory_module
from sct_core.memory import FORMAT_VERSION, ExperienceMemory, MemoryFileError


def _steps(n, start=0, f=4, d=7):
    feats = np.arange(start, start + n, dtype=float)[:, None] * np.ones(f)
    return feats, -feats[:, :1] * np.ones(d)


def test_fifo_eviction_per_task():
    mem = ExperienceMemory(capacity_steps_per_task=5, capacity_images_per_task=2)
    feats, acts = _steps(8)
    mem.extend("a", feats[:3], acts[:3])
    mem.extend("a", feats[3:], acts[3:])
    mem.extend("b", *_steps(2, 100))
    np.testing.assert_array_equal(mem.features("a"), feats[3:])  # the 5 most recent, in order
    np.testing.assert_array_equal(mem.actions("a"), acts[3:])
    assert mem.num_steps("b") == 2  # other tasks untouched
    imgs = np.arange(4, dtype=np.uint8)[:, None, None, None] * np.ones((4, 2, 2, 3), np.uint8)
    for img in imgs:
        mem.add_images("a", img)
    np.testing.assert_array_equal(mem.success_images("a"), imgs[2:])


def test_add_and_accessors():
    mem = ExperienceMemory()
    assert mem.tasks() == [] and mem.features("x").shape == (0, 0) and mem.num_images("x") == 0
    mem.add("x", np.ones(3), np.zeros(7))
    mem.add_images("y", np.zeros((4, 4, 3), np.uint8))
    assert mem.tasks() == ["x", "y"]
    view = mem.features("x")
    with pytest.raises(ValueError):
        view[0, 0] = 5.0  # read-only: the memory cannot be changed behind its back
    mem.clear("x")
    assert mem.tasks() == ["y"]
    mem.clear()
    assert mem.tasks() == []


def test_bad_additions_raise_and_leave_memory_untouched():
    mem = ExperienceMemory()
    mem.extend("t", *_steps(2))
    with pytest.raises(ValueError, match=r"features must have shape \(n, 4\)"):
        mem.extend("t", np.zeros((1, 5)), np.zeros((1, 7)))
    with pytest.raises(ValueError, match=r"actions must have shape \(n, 7\)"):
        mem.extend("t", np.zeros((1, 4)), np.zeros((1, 6)))
    with pytest.raises(ValueError, match=r"features must have shape \(3, N\)"):
        mem.extend("t", np.zeros((2, 4)), np.zeros((3, 7)))
    assert mem.num_steps("t") == 2 and len(mem.features("t")) == 2
    with pytest.raises(ValueError, match="images must be uint8"):
        mem.add_images("t", np.zeros((4, 4, 3)))
    with pytest.raises(ValueError, match="task must be a non-empty string"):
        mem.add(3, np.ones(4), np.ones(7))
    with pytest.raises(ValueError, match="capacity_steps_per_task must be an integer >= 1"):
        ExperienceMemory(0)


def test_merge_appends_in_order():
    episodes = []
    for e in range(3):
        m = ExperienceMemory()
        m.extend("t", *_steps(2, 10 * e))
        m.add_images("t", np.full((1, 2, 2, 3), e, np.uint8))
        episodes.append(m)
    merged = ExperienceMemory(capacity_steps_per_task=5)
    for m in episodes:
        merged.merge(m)
    sequential = ExperienceMemory(capacity_steps_per_task=5)
    for e in range(3):
        sequential.extend("t", *_steps(2, 10 * e))
        sequential.add_images("t", np.full((1, 2, 2, 3), e, np.uint8))
    assert merged == sequential
    np.testing.assert_array_equal(merged.features("t")[:, 0], [1, 10, 11, 20, 21])


task_names = st.text(st.characters(codec="utf-8", exclude_categories=["Cs"]), min_size=1, max_size=12)
contents = st.tuples(
    st.integers(0, 4).flatmap(
        lambda n: st.tuples(
            arrays(np.float64, (n, 3), elements=st.floats(allow_nan=False, allow_infinity=False)),
            arrays(np.float64, (n, 7), elements=st.floats(allow_nan=False, allow_infinity=False)),
        )
    ),
    arrays(np.uint8, st.tuples(st.integers(0, 3), st.just(3), st.just(2), st.just(3))),
)


@given(st.dictionaries(task_names, contents, max_size=4))
def test_save_load_round_trips_exactly(tmp_path_factory, tasks):
    mem = ExperienceMemory(capacity_steps_per_task=50, capacity_images_per_task=7)
    for name, ((feats, acts), imgs) in tasks.items():
        mem.extend(name, feats, acts)
        mem.add_images(name, imgs)
    path = tmp_path_factory.mktemp("mem") / "memory.npz"
    mem.save(path)
    back = ExperienceMemory.load(path)
    assert back == mem
    assert back.tasks() == mem.tasks()
    assert [p.name for p in path.parent.iterdir()] == ["memory.npz"]  # no temp file left behind


def test_failed_save_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "m.npz"
    old = ExperienceMemory()
    old.extend("t", *_steps(3))
    old.save(path)

    def broken_savez(f, **arrays):
        f.write(b"PK\x03\x04 half a file")
        raise OSError("disk full")

    monkeypatch.setattr(memory_module.np, "savez", broken_savez)
    new = ExperienceMemory()
    new.extend("t", *_steps(5))
    with pytest.raises(OSError, match="disk full"):
        new.save(path)
    monkeypatch.undo()
    assert ExperienceMemory.load(path) == old
    assert [p.name for p in tmp_path.iterdir()] == ["m.npz"]


def _good_file(tmp_path):
    mem = ExperienceMemory()
    mem.extend("t", *_steps(50, f=64))
    mem.add_images("t", np.zeros((3, 16, 16, 3), np.uint8))
    return mem.save(tmp_path / "good.npz")


def test_missing_truncated_and_malformed_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="memory file not found"):
        ExperienceMemory.load(tmp_path / "nope.npz")
    good = _good_file(tmp_path)
    data = good.read_bytes()
    for cut in (len(data) // 2, len(data) - 30, 10):
        bad = tmp_path / f"cut{cut}.npz"
        bad.write_bytes(data[:cut])
        with pytest.raises(MemoryFileError, match="truncated or malformed"):
            ExperienceMemory.load(bad)
    text = tmp_path / "text.npz"
    text.write_text("not a zip")
    with pytest.raises(MemoryFileError, match="not a memory .npz.*starts with b'not '"):
        ExperienceMemory.load(text)


def _rewrite(tmp_path, **changes):
    with np.load(_good_file(tmp_path)) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays.update(changes)
    for k, v in changes.items():
        if v is None:
            del arrays[k]
    path = tmp_path / "edited.npz"
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    return path


@pytest.mark.parametrize(
    "changes, match",
    [
        (dict(format_version=np.array(FORMAT_VERSION + 1)), f"format version {FORMAT_VERSION + 1}"),
        (dict(format_version=None), "missing entry 'format_version'"),
        (dict(tasks=None), "missing entry 'tasks'"),
        (dict(actions_0=None), "missing entry 'actions_0'"),
        (dict(capacity=np.array([1.5, 2.0])), "capacity must be 2 integers"),
        (dict(tasks=np.array([1, 2])), "tasks must be a 1-D string array"),
        (dict(actions_0=np.zeros((49, 7))), "inconsistent contents"),
        (dict(images_0=np.zeros((3, 16, 16, 3))), "inconsistent contents: images must be uint8"),
        (dict(tasks=np.array([{"x": 1}], dtype=object)), "truncated or malformed"),  # pickled
    ],
)
def test_wrong_version_and_malformed_contents(tmp_path, changes, match):
    with pytest.raises(MemoryFileError, match=match):
        ExperienceMemory.load(_rewrite(tmp_path, **changes))


@given(
    st.lists(st.integers(0, 6), min_size=1, max_size=6),
    st.integers(1, 10),
    st.integers(0, 2**32 - 1),
)
def test_cached_feature_sq_norms_follow_every_change(batches, capacity, seed):
    """The squared norms LWME reads stay equal to ||v_i||² of the stored features (FIFO included)."""
    rng = np.random.default_rng(seed)
    mem = ExperienceMemory(capacity_steps_per_task=capacity)
    for n in batches:
        mem.extend("t", rng.normal(size=(n, 5)) * 10, rng.normal(size=(n, 7)))
        feats = mem.features("t")
        np.testing.assert_allclose(mem.feature_sq_norms("t"), np.sum(feats**2, axis=1), rtol=1e-13)
        assert len(mem.feature_sq_norms("t")) == mem.num_steps("t")
    copy = ExperienceMemory(capacity_steps_per_task=capacity)
    copy.merge(mem)
    np.testing.assert_array_equal(copy.feature_sq_norms("t"), mem.feature_sq_norms("t"))
    assert mem.feature_sq_norms("unknown").shape == (0,)
    if mem.num_steps("t"):
        with pytest.raises(ValueError, match="read-only"):  # like the features
            mem.feature_sq_norms("t")[0] = 0.0


def test_loaded_memory_has_its_sq_norms(tmp_path):
    mem = ExperienceMemory()
    feats, acts = _steps(6)
    mem.extend("a", feats, acts)
    back = ExperienceMemory.load(mem.save(tmp_path / "m.npz"))
    np.testing.assert_allclose(back.feature_sq_norms("a"), np.sum(feats**2, axis=1), rtol=1e-15)
    mem.clear("a")
    assert mem.feature_sq_norms("a").shape == (0,)
