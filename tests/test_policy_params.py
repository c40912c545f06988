"""Paper-preset parameter counts (the paper's architecture table) and config basics."""

import json

import pytest

from lcdp.policy import train as train_mod
from lcdp.policy.config import ConfigError, PolicyConfig, RunConfig, parse_past
from lcdp.policy.window import Past, horizon_for


def _dry(capsys, *argv):
    import argparse

    p = argparse.ArgumentParser()
    train_mod.add_arguments(p)
    assert train_mod.run(p.parse_args(["--dry-run", *argv])) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    return json.loads(lines[0])


@pytest.mark.parametrize("arch,context,total,denoiser", [
    ("unet_film", 2, 89e6, 67e6),
    ("unet_film", 80, 235e6, 212e6),
    ("unet_xattn", 2, 151e6, 129e6),
    ("unet_xattn", 80, 151e6, 129e6),
    ("dit", 2, 131e6, 109e6),
    ("dit", 80, 131e6, 109e6),
])
def test_paper_preset_counts(capsys, arch, context, total, denoiser):
    counts = _dry(capsys, "--task", "push-return", "--preset", "paper", "--arch", arch, "--context", str(context))
    assert set(counts) == {"encoder_params", "denoiser_params", "total_params"}
    assert abs(counts["total_params"] - total) / total < 0.10, counts
    assert abs(counts["denoiser_params"] - denoiser) / denoiser < 0.10, counts
    assert abs(counts["encoder_params"] - 22.4e6) / 22.4e6 < 0.02, counts
    assert counts["total_params"] == counts["encoder_params"] + counts["denoiser_params"]


def test_tiny_and_state_dry_run(capsys):
    tiny = _dry(capsys, "--task", "push-t", "--preset", "tiny", "--arch", "unet_xattn", "--context", "8")
    assert tiny["total_params"] < 5e6
    state = _dry(capsys, "--task", "push-return", "--obs", "state", "--arch", "dit")
    assert state["encoder_params"] == 0


def test_horizon_rule():
    assert [horizon_for(p) for p in (1, 2, 5, 10)] == [16, 16, 20, 24]
    for t in (4, 8, 12, 16, 20, 32, 48, 80):
        assert horizon_for(t) == t + 16
    for p in range(1, 93):
        h = horizon_for(p)
        assert h % 4 == 0 and 14 <= h - p <= 17
    assert parse_past("full", 8) == 8 and parse_past("short:2", 8) == 2
    with pytest.raises(ConfigError):
        parse_past("short:9", 8)
    # the setting is parsed once, into a Past that writes back as it was read
    assert PolicyConfig(past="short:3", context=8).past_setting == Past(3) and str(Past(3)) == "short:3"
    assert Past.parse("full") == Past() and str(Past()) == "full" and Past.parse("full").horizon(8) == 8
    with pytest.raises(ConfigError, match="integer K"):
        PolicyConfig(past="short:x", context=8).past_horizon


def test_yaml_config_and_overrides(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("policy:\n  arch: dit\n  context: 12\ntrain:\n  steps: 7\n")
    cfg = RunConfig.from_yaml(f)
    assert cfg.policy.arch == "dit" and cfg.train.steps == 7
    f.write_text("policy:\n  archh: dit\n")
    with pytest.raises(ConfigError, match="archh"):
        RunConfig.from_yaml(f)
    import argparse

    p = argparse.ArgumentParser()
    train_mod.add_arguments(p)
    f.write_text("policy:\n  arch: dit\n  context: 12\n")
    cfg = train_mod.build_config(p.parse_args(["--config", str(f), "--context", "20", "--history", "progressive",
                                               "--min-context", "4"]))
    assert cfg.policy.context == 20 and cfg.policy.arch == "dit" and cfg.policy.min_context == 4
    with pytest.raises(ConfigError):
        train_mod.build_config(p.parse_args(["--arch", "dit", "--context", "4", "--past", "short:9"]))


def test_stride_16_trunk_keeps_the_weights_and_doubles_the_keypoint_maps():
    import torch

    from lcdp.policy.encoder import ResNet18Trunk

    x = torch.zeros(1, 3, 112, 112)
    standard, finer = ResNet18Trunk(8, 32), ResNet18Trunk(8, 16)
    assert standard(x).shape[-2:] == (4, 4) and finer(x).shape[-2:] == (7, 7)
    assert {k: v.shape for k, v in standard.state_dict().items()} == {k: v.shape for k, v in finer.state_dict().items()}
    with pytest.raises(ConfigError, match="trunk_stride must be 16 or 32"):
        PolicyConfig(trunk_stride=8).validate()
