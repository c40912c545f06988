"""Benchmarks: bench_train prints a table and, last, one JSON line with both throughputs; bench policy
reports the ring and re-encoding side by side; bench gpu refuses without CUDA."""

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


def test_bench_policy_reports_both_strategies(capsys):
    """Ring vs re-encode per T_o: the ring encodes min(T_o, n) frames per replanning, re-encoding all T_o;
    where those are the same frames it is one call, timed once."""
    import argparse

    from lcdp.eval.bench import policy as bench_policy

    parser = argparse.ArgumentParser()
    bench_policy.add_arguments(parser)
    assert bench_policy.run(parser.parse_args(["--preset", "tiny", "--contexts", "2,16", "--repeats", "1"])) == 0
    out = capsys.readouterr().out.strip().splitlines()
    result = json.loads(out[-1])
    rows = {r["context"]: r for r in result["rows"]}
    assert [(rows[t]["ring"]["frames_encoded"], rows[t]["reencode"]["frames_encoded"]) for t in (2, 16)] == [(2, 2), (8, 16)]
    assert rows[2]["ring"]["encoder_s_per_replan"] == rows[2]["reencode"]["encoder_s_per_replan"]
    assert rows[16]["encoder_work_ratio"] == 2.0 and "ring_never_slower" in result
    assert any(line.startswith("ring encoder time <= re-encoding's") for line in out)


def test_bench_gpu_refuses_cleanly_without_cuda():
    from lcdp.tests.helpers import run_lcdp

    gpu = run_lcdp("bench", "gpu", timeout=120, env={"CUDA_VISIBLE_DEVICES": ""})
    assert gpu.returncode == 2 and "no CUDA device here" in gpu.stderr and "Traceback" not in gpu.stderr
