"""`lcdp datagen` refuses bad flags and unusable `--out` paths up front: one line, exit 2, naming the
flag and the fix, and nothing created or changed."""

import stat

import pytest

from lcdp.cli import main as lcdp_main
from lcdp.datagen.dataset import Dataset
from lcdp.policy.synthetic import make_dataset


def _datagen(capsys, *args):
    code = lcdp_main(["datagen", "push-return", "--n", "1", "--quiet", *map(str, args)])
    err = capsys.readouterr().err.strip().splitlines()
    assert "Traceback" not in "\n".join(err)
    return code, err


@pytest.mark.parametrize("flags, named", [(["--seed", "-5"], "--seed"), (["--workers", "-2"], "--workers"),
                                          (["--workers", "0"], "--workers"), (["--n", "0"], "--n")])
def test_bad_flags_are_refused_before_anything_is_created(tmp_path, capsys, flags, named):
    out = tmp_path / "d.zarr"
    code, err = _datagen(capsys, "--out", out, "--no-images", *flags)
    assert code == 2 and len(err) == 1 and named in err[0], err
    assert not out.exists()


def test_an_out_that_is_a_file_is_refused(tmp_path, capsys):
    a_file = tmp_path / "notes.txt"
    a_file.write_text("keep me")
    code, err = _datagen(capsys, "--out", a_file, "--no-images")
    assert code == 2 and f"--out {a_file} is a file" in err[-1], err
    assert a_file.read_text() == "keep me"


def test_an_empty_read_only_out_is_refused_not_replaced(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    empty.chmod(0o555)
    try:
        code, err = _datagen(capsys, "--out", empty, "--no-images")
        assert code == 2 and f"--out {empty} is not writable" in err[-1], err
        assert empty.is_dir() and stat.S_IMODE(empty.stat().st_mode) == 0o555 and not list(empty.iterdir())
    finally:
        empty.chmod(0o755)


def test_an_out_in_a_read_only_folder_is_refused_naming_out(tmp_path, capsys):
    parent = tmp_path / "locked"
    parent.mkdir()
    parent.chmod(0o555)
    try:
        inside = parent / "d.zarr"
        code, err = _datagen(capsys, "--out", inside, "--no-images")
        assert code == 2 and f"--out {inside}" in err[-1] and "creating" not in err[-1], err
        assert not list(parent.iterdir())
    finally:
        parent.chmod(0o755)


@pytest.mark.parametrize("images", [False, True])
def test_images_or_not_must_match_the_existing_dataset(tmp_path, capsys, images):
    out = make_dataset(tmp_path / "d.zarr", n_episodes=2, length=8, images=images)
    code, err = _datagen(capsys, "--out", out, "--n", "4", *(["--no-images"] if images else []))  # the opposite
    assert code == 2 and "--no-images" in err[-1] and str(out) in err[-1], err
    assert Dataset(out).n_episodes == 2


@pytest.mark.parametrize("command", [
    ["datagen", "push-return", "--no-images", "--workers", "-2"],
    ["eval", "push-return", "--policy", "expert", "--workers", "-2"],
    ["quickstart", "--workers", "0"],
    ["train", "--dry-run", "--task", "push-return", "--workers", "-1"],
])
def test_every_workers_flag_refuses_a_count_below_its_least(tmp_path, capsys, command):
    code = lcdp_main([*command, "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and "--workers" in err[-1] and "Traceback" not in "\n".join(err), err
    assert not (tmp_path / "out").exists()
