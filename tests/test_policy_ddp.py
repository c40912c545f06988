"""`torchrun --nproc_per_node 2` on CPU (gloo) trains a tiny model end to end."""

import json
import os
import subprocess
import sys

import pytest

from lcdp.policy.checkpoint import load_policy
from lcdp.policy.synthetic import make_dataset


@pytest.mark.slow
@pytest.mark.parametrize("obs", ["image"])
def test_torchrun_two_ranks(tmp_path, obs):
    ds = make_dataset(tmp_path / "ds.zarr", n_episodes=3, length=20, image_size=32)
    out = tmp_path / "run"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "lcdp.policy.train", "--data", str(ds), "--out", str(out), "--obs", obs,
           "--arch", "unet_film", "--context", "2", "--steps", "4", "--batch-size", "4", "--warmup-steps", "1",
           "--val-every", "2", "--val-windows", "2", "--action-val-windows", "1", "--num-inference-steps", "2",
           "--history", "random_sprinkle", "--min-context", "1", "--threads", "1"]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summaries = [json.loads(l) for l in proc.stdout.splitlines() if l.startswith("{")]
    assert len(summaries) == 1 and summaries[0]["step"] == 4  # rank 0 reports
    assert "x2 ranks" in proc.stderr
    policy = load_policy(out / "checkpoints" / "latest")
    assert policy.checkpoint_meta["step"] == 4
