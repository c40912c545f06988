"""bench_train prints a table and, last, one JSON line with both throughputs."""

import json

import torch

from lcdp.eval.bench.train import bench_train

torch.set_num_threads(1)


def test_bench_train_json_line(capsys):
    result = bench_train(context=4, batch_size=2, steps=1, warmup=0, n_episodes=2, episode_length=12)
    lines = capsys.readouterr().out.strip().splitlines()
    assert json.loads(lines[-1]) == result and len(lines) > 2
    assert result["end_to_end_samples_per_s"] > 0 and result["cached_samples_per_s"] > 0
    ratio = result["cached_samples_per_s"] / result["end_to_end_samples_per_s"]
    assert abs(result["speedup"] - ratio) <= 0.02 * ratio + 0.01
