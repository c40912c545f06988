"""The zarr dataset: layout, crash safety, refusal of foreign paths."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
import zarr

from lcdp.datagen.dataset import Dataset, DatasetWriter, NotAnLcdpDataset

META = {"task": "push-return", "modes": ["left", "right"], "fps": 10.0}


def _episode(i: int, length: int | None = None) -> dict:
    rng = np.random.default_rng(i)
    T = length or 30 + 7 * i
    return {
        "overhead_image": rng.integers(0, 256, (T, 128, 128, 3), dtype=np.uint8),
        "wrist_image": rng.integers(0, 256, (T, 128, 128, 3), dtype=np.uint8),
        "proprio": rng.normal(size=(T, 2)).astype(np.float32),
        "action": rng.normal(size=(T, 2)).astype(np.float32),
        "state": np.full((T, 5), i, dtype=np.float32),
    }


def _add(writer, i):
    return writer.add_episode(_episode(i), mode=META["modes"][i % 2], seed=i, source="scripted",
                              task_success=True, manipulation_completion=True, info={"i": i})


def test_layout_and_episode_ends_agree(tmp_path):
    path = tmp_path / "d.zarr"
    writer = DatasetWriter(path, META)
    for i in range(3):
        assert _add(writer, i) == i
    root = zarr.open_group(str(path), mode="r", zarr_format=2)
    ends = root["meta/episode_ends"][:]
    lengths = [30, 37, 44]
    np.testing.assert_array_equal(ends, np.cumsum(lengths))
    assert ends.dtype == np.int64
    for key in ("overhead_image", "wrist_image", "proprio", "action", "state"):
        assert root[f"data/{key}"].shape[0] == ends[-1]
    assert root["data/overhead_image"].dtype == np.uint8 and root["data/overhead_image"].shape[1:] == (128, 128, 3)
    assert (path / ".zgroup").exists()  # zarr format 2 on disk
    ds = Dataset(path)
    assert ds.n_episodes == 3 and ds.modes() == ["left", "right", "left"]
    for i in range(3):
        np.testing.assert_array_equal(ds.episode(i)["state"], _episode(i)["state"])
        assert ds.episode_meta(i).info == {"i": i} and ds.episode_meta(i).seed == i


def test_append_reopens_and_continues(tmp_path):
    path = tmp_path / "d.zarr"
    _add(DatasetWriter(path, META), 0)
    writer = DatasetWriter(path, META)
    assert writer.n_episodes == 1
    _add(writer, 1)
    assert Dataset(path).n_episodes == 2
    with pytest.raises(ValueError, match="refusing to append"):
        DatasetWriter(path, {**META, "task": "push-t"})


def test_not_an_lcdp_dataset_is_refused(tmp_path):
    with pytest.raises(NotAnLcdpDataset, match="not an lcdp dataset"):
        Dataset(tmp_path / "nothing-here")
    foreign = zarr.open_group(str(tmp_path / "foreign.zarr"), mode="w", zarr_format=2)
    foreign.create_array("x", shape=(3,), dtype="f4")
    with pytest.raises(NotAnLcdpDataset, match="format"):
        Dataset(tmp_path / "foreign.zarr")
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "file.txt").write_text("hello")
    with pytest.raises(NotAnLcdpDataset):
        DatasetWriter(tmp_path / "junk", META)


def test_rejects_inconsistent_episodes(tmp_path):
    writer = DatasetWriter(tmp_path / "d.zarr", META)
    bad = _episode(0)
    bad["action"] = bad["action"][:-1]
    with pytest.raises(ValueError, match="same non-zero number of frames"):
        writer.add_episode(bad, mode="left", seed=0, source="scripted", task_success=True, manipulation_completion=True)
    with pytest.raises(ValueError, match="mode"):
        writer.add_episode(_episode(0), mode="up", seed=0, source="scripted", task_success=True,
                           manipulation_completion=True)
    assert Dataset(tmp_path / "d.zarr").n_episodes == 0


WRITER_SCRIPT = textwrap.dedent(
    """
    import sys
    sys.path.insert(0, {tests!r})
    from test_dataset import META, _add
    from lcdp.datagen.dataset import DatasetWriter
    writer = DatasetWriter({path!r}, META)
    i = writer.n_episodes
    while True:
        _add(writer, i)
        print(i, flush=True)
        i += 1
    """
)


@pytest.mark.parametrize("delay", [0.0, 0.05, 0.1])
def test_sigkill_mid_episode_leaves_only_complete_episodes(tmp_path, delay):
    """Kill the writer `delay` s after it finished an episode, i.e. while it writes the next one."""
    path = tmp_path / "d.zarr"
    script = WRITER_SCRIPT.format(tests=os.path.dirname(__file__), path=str(path))
    for round_ in range(2):  # kill, then resume and kill again
        proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
        reported = [int(proc.stdout.readline()) for _ in range(2)]
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        reported += [int(line) for line in proc.stdout.read().split()]
        proc.wait()
        ds = Dataset(path)
        # Every episode the writer reported is there; at most the one being written may be missing
        # or present, never half of it.
        assert ds.n_episodes >= (reported[-1] + 1 if reported else 0)
        for i in range(ds.n_episodes):
            got = ds.episode(i)
            want = _episode(i)
            assert got.keys() == want.keys()
            for key in want:
                np.testing.assert_array_equal(got[key], want[key])
            assert ds.episode_meta(i).info == {"i": i}
    # A writer opened after the kills drops the partial tail and appends cleanly.
    writer = DatasetWriter(path, META)
    n = writer.n_episodes
    _add(writer, n)
    ds = Dataset(path)
    assert ds.n_episodes == n + 1
    np.testing.assert_array_equal(ds.episode(n)["state"], _episode(n)["state"])
    root = zarr.open_group(str(path), mode="r", zarr_format=2)
    assert root["data/state"].shape[0] == ds.episode_ends[-1]
