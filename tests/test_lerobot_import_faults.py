"""`import-lerobot` is atomic and stays inside SRC: a kill at any write leaves no DST or the whole one, a
failed import leaves nothing that blocks the retry, paths leading out of SRC are refused, info.json's
counts are checked, and cameras the task has no place for are named."""

import json
import shutil

import pytest

from lcdp import durable
from lcdp.cli import main
from lcdp.datagen.dataset import Dataset
from lcdp.policy.synthetic import make_dataset
from lcdp.tests.helpers import run_lcdp

pa = pytest.importorskip("pyarrow")
pytest.importorskip("av")


@pytest.fixture(scope="module")
def export(tmp_path_factory):
    root = tmp_path_factory.mktemp("lerobot")
    data = make_dataset(root / "d.zarr", n_episodes=3, length=8, image_size=128)
    assert main(["dataset", "export-lerobot", str(data), str(root / "lr"), "--quiet"]) == 0
    return root / "lr"


@pytest.fixture
def src(export, tmp_path):
    copy = tmp_path / "src"
    shutil.copytree(export, copy)
    return copy


def _info(src, **changes):
    path = src / "meta" / "info.json"
    info = json.loads(path.read_text())
    info.update(changes)
    path.write_text(json.dumps(info))
    return info


def _leftovers(dst):
    return [p.name for p in dst.parent.iterdir() if p.name.startswith(f".{dst.name}.")]


def test_a_kill_at_every_write_leaves_no_dst_or_the_whole_one(src, tmp_path):
    dst = tmp_path / "dst.zarr"
    for k in range(1, 100):
        proc = run_lcdp("dataset", "import-lerobot", src, dst, "--quiet", env={durable.FAULT_ENV: str(k)})
        if proc.returncode == 0:
            break
        assert proc.returncode == durable.FAULT_EXIT, proc.stderr
        assert not dst.exists() or not any(dst.iterdir()), f"a kill at write {k} left a partial {dst}"
    assert k > 3  # the kills did fall between the episodes' writes
    assert Dataset(dst).n_episodes == 3
    assert _leftovers(dst) == []  # the killed imports' staging folders are gone


def test_a_failed_import_leaves_nothing_that_blocks_the_retry(src, tmp_path, capsys):
    (src / "meta" / "lcdp.json").unlink()  # as a dataset from elsewhere: no lcdp metadata
    episodes = next((src / "meta" / "episodes").glob("*/*.parquet"))
    table = pa.parquet.read_table(episodes)
    pa.parquet.write_table(table.drop([c for c in table.column_names if c.startswith("lcdp/")]), episodes)
    _info(src, features={k: v for k, v in _info(src)["features"].items() if "images" not in k})
    dst = tmp_path / "dst.zarr"
    argv = ["dataset", "import-lerobot", str(src), str(dst), "--task", "push-return", "--quiet"]
    assert main(argv) == 2
    assert "pass --mode" in capsys.readouterr().err
    assert not dst.exists() and _leftovers(dst) == []
    assert main([*argv, "--mode", "left"]) == 0
    assert Dataset(dst).modes() == ["left"] * 3


@pytest.mark.parametrize("field, value", [("data_path", "../outside/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"),
                                          ("data_path", "/etc/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"),
                                          ("video_path", "/tmp/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4")])
def test_paths_leading_out_of_src_are_refused(src, tmp_path, capsys, field, value):
    outside = tmp_path / "outside"
    shutil.copytree(src / "data", outside)  # what a crafted dataset would make the import read
    _info(src, **{field: value})
    assert main(["dataset", "import-lerobot", str(src), str(tmp_path / "dst.zarr"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"{field} '{value.split('{')[0]}" in err and "leads outside the dataset folder" in err
    assert not (tmp_path / "dst.zarr").exists()


def test_info_counts_are_checked_against_the_files(src, tmp_path, capsys):
    _info(src, total_episodes=50)
    assert main(["dataset", "import-lerobot", str(src), str(tmp_path / "dst.zarr"), "--quiet"]) == 2
    assert "says 50 episodes, meta/episodes/ lists 3" in capsys.readouterr().err


def test_a_camera_the_task_has_no_place_for_is_named_and_not_listed(src, tmp_path, capsys):
    info = _info(src)
    feats = info["features"]
    feats["observation.images.front"] = feats.pop("observation.images.wrist")
    _info(src, features=feats)
    dst = tmp_path / "dst.zarr"
    assert main(["dataset", "import-lerobot", str(src), str(dst), "--quiet"]) == 0
    assert "not importing observation.images.front" in capsys.readouterr().err
    ds = Dataset(dst)
    assert ds.attrs["cameras"] == ["overhead"] and "wrist_image" not in ds.keys
    assert [k for k, v in ds.attrs["schema"]["obs"].items() if v["kind"] == "rgb"] == ["overhead_image"]


@pytest.mark.parametrize("content, named", [("[1, 2]", "holds a JSON list"), ("", "is not valid JSON")])
def test_an_info_json_that_is_not_an_object_is_one_line(src, tmp_path, capsys, content, named):
    (src / "meta" / "info.json").write_text(content)
    assert main(["dataset", "import-lerobot", str(src), str(tmp_path / "dst.zarr"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "info.json" in err and named in err and len(err.strip().splitlines()) == 1
