"""SIGKILL of `lcdp datagen` or `lcdp eval` leaves no process behind: the pool workers (and the
resource tracker) die with their parent (lcdp.lifetime)."""

import os
import signal
import time
from pathlib import Path

import pytest

from lcdp.datagen.dataset import Dataset, NotAnLcdpDataset
from lcdp.tests.helpers import Lcdp


def _stat(pid: int) -> tuple[int, str, int] | None:
    """(parent pid, state, start time) of a process, None once it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()
    return int(fields[1]), fields[0], int(fields[19])


def _descendants(root: int) -> dict[int, int]:
    """pid -> start time of every process below `root`."""
    parents = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit() and (stat := _stat(int(entry))) is not None:
            parents[int(entry)] = stat
    found, frontier = {}, [root]
    while frontier:
        pid = frontier.pop()
        for child, (ppid, _, start) in parents.items():
            if ppid == pid and child not in found:
                found[child] = start
                frontier.append(child)
    return found


def _alive(pid: int, start: int) -> bool:
    stat = _stat(pid)
    return stat is not None and stat[2] == start and stat[1] not in ("Z", "X")


def _datagen_started(out: Path) -> bool:
    try:
        return Dataset(out).n_episodes >= 1
    except NotAnLcdpDataset:
        return False


def _eval_started(out: Path) -> bool:
    records = out / "trials.jsonl"
    return records.exists() and records.read_text().count("\n") >= 1


CASES = {
    "datagen --workers 1": (["datagen", "push-return", "--n", "40", "--workers", "1", "--no-images", "--quiet"],
                            _datagen_started, 1),
    "eval --workers 2": (["eval", "push-return", "--policy", "expert", "--trials", "40", "--time-limit", "3",
                          "--workers", "2", "--quiet"], _eval_started, 2),
}


@pytest.mark.parametrize("case", list(CASES))
def test_sigkill_of_the_parent_leaves_no_process_behind(case, tmp_path):
    args, started, workers = CASES[case]
    out = tmp_path / "out"
    with Lcdp(*args, "--out", out) as parent:
        deadline = time.monotonic() + 240
        while not started(out):  # the workers are at work
            assert parent.proc.poll() is None, parent.stderr()
            assert time.monotonic() < deadline, "the run never got going"
            time.sleep(0.2)
        below = _descendants(parent.proc.pid)
        assert len(below) >= workers + 1, below  # the pool's workers and the resource tracker
        os.kill(parent.proc.pid, signal.SIGKILL)
        parent.proc.wait()
    deadline = time.monotonic() + 10
    while any(_alive(pid, start) for pid, start in below.items()) and time.monotonic() < deadline:
        time.sleep(0.2)
    left = [pid for pid, start in below.items() if _alive(pid, start)]
    for pid in left:  # do not leave them to the rest of the suite
        os.kill(pid, signal.SIGKILL)
    assert not left, f"{len(left)} of the {len(below)} processes of `lcdp {case}` outlived it by 10 s"
