"""The config is the one definition of every knob: `lcdp train` flags come from its fields, a RunConfig
written to YAML is what `--config` reads back, the context cap is refused up front, and dry runs read a
task's dims from the registry."""

import argparse
import dataclasses
import json
import re
import subprocess
import sys

import pytest

import lcdp.envs
from lcdp.policy import flags
from lcdp.policy import train as train_mod
from lcdp.policy.config import MAX_CONTEXT, ConfigError, PolicyConfig, RunConfig, TrainConfig, policy_config_from_dict


def _parser():
    p = argparse.ArgumentParser()
    train_mod.add_arguments(p)
    return p


def _build(*argv):
    return train_mod.build_config(_parser().parse_args(list(argv)))


def test_context_over_the_cap_is_refused_before_any_data_is_read(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "lcdp.cli", "train", "--data", "/nonexistent", "--context",
                           str(MAX_CONTEXT + 1), "--out", str(tmp_path / "X")], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "92-frame limit" in lines[0] and "nonexistent" not in lines[0], proc.stderr
    assert not (tmp_path / "X").exists()
    assert MAX_CONTEXT == 92 and _build("--context", "92").policy.context == 92
    (tmp_path / "c.yaml").write_text("policy:\n  context: 100\n")
    with pytest.raises(ConfigError, match="92-frame limit"):
        _build("--config", str(tmp_path / "c.yaml"))


def _usage_options(parser) -> dict[str, list[str] | None]:
    """Every option the usage line shows, with its choices (argparse's public output, no private members)."""
    usage = " ".join(parser.format_usage().split()[2:])  # after "usage: PROG" (PROG is "-c" under xdist)
    return {flag: choices.split(",") if choices else None
            for flag, choices in re.findall(r"\[?(--?[\w-]+)(?: \{([^}]*)\})?", usage)}


def test_flags_are_the_config_fields_spelt_as_before():
    p = _parser()
    options = _usage_options(p)
    spelt = set(options)
    for flag in ("--task", "--data", "--arch", "--preset", "--obs", "--context", "--past", "--history",
                 "--min-context", "--steps", "--batch-size", "--device", "--seed", "--out", "--config", "--resume",
                 "--encoder-from", "--freeze-encoder", "--dry-run", "--prediction", "--no-embedding-cache",
                 "--threads", "--stop-after", "--lr", "--weight-decay", "--warmup-steps", "--grad-clip",
                 "--val-every", "--val-ratio", "--val-windows", "--action-val-windows", "--num-inference-steps",
                 "--log-every", "--workers", "--sprinkle-p"):
        assert flag in spelt, flag
    generated = {flags.flag_name(f) for _, f in flags.flag_fields()}
    assert spelt - generated - {"-h", "--help"} == {"--config", "--resume", "--threads", "--stop-after", "--dry-run"}
    assert "--keep-top" not in spelt  # a YAML-only knob
    choices = options
    assert choices["--task"] == lcdp.envs.TASKS.names() and choices["--arch"] == ["unet_film", "unet_xattn", "dit"]
    cfg = _build("--prediction", "sample", "--no-embedding-cache", "--lr", "3e-4", "--history", "progressive",
                 "--min-context", "2", "--context", "6", "--task", "push-t", "--sprinkle-p", "0.5")
    assert cfg.policy.prediction_type == "sample" and cfg.train.embedding_cache is False
    assert cfg.train.lr == 3e-4 and cfg.train.sprinkle_p == 0.5 and cfg.train.task == "push-t"
    assert cfg.policy.min_context == 2 and cfg.policy.context == 6
    with pytest.raises(SystemExit):
        _parser().parse_args(["--arch", "resnet"])


def test_min_context_is_resolved_in_one_place():
    assert _build("--context", "8").policy.min_context == 8  # fixed history: T_o
    assert _build("--context", "8", "--min-context", "3").policy.min_context == 8
    assert _build("--context", "8", "--history", "random_sprinkle").policy.min_context == 1
    assert _build("--context", "8", "--history", "progressive", "--min-context", "3").policy.min_context == 3
    assert PolicyConfig(context=8).resolved().min_context == 8  # a policy alone keeps its range
    assert PolicyConfig(context=8, min_context=3).resolved().min_context == 3
    with pytest.raises(ConfigError, match="min_context"):
        PolicyConfig(context=8, min_context=9).resolved()


def test_run_config_yaml_round_trip_through_train_config_flag(tmp_path):
    cfg = RunConfig(
        policy=PolicyConfig(arch="dit", obs="state", context=12, past="short:4", min_context=4, crop_shape=[100, 96],
                            prediction_type="sample", norm_min_half=0.02),
        train=TrainConfig(task="push-return", data=str(tmp_path / "d.zarr"), out=str(tmp_path / "run"), steps=77,
                          lr=3e-4, betas=[0.9, 0.99], history="progressive", sprinkle_p=0.7, embedding_cache=False),
    )
    path = cfg.write_yaml(tmp_path / "cell" / "train.yaml")
    assert RunConfig.from_yaml(path) == cfg
    assert _build("--config", str(path)) == cfg.resolved()
    cfg.write(tmp_path / "written")
    assert _build("--config", str(tmp_path / "written" / "config.yaml")) == cfg.resolved()
    assert RunConfig.from_dict(json.loads((tmp_path / "written" / "config.json").read_text())) == cfg
    # what a run records (resolved) reads back as itself
    resolved = cfg.resolved()
    resolved.write(tmp_path / "again")
    assert _build("--config", str(tmp_path / "again" / "config.yaml")) == resolved


def test_checkpoint_configs_of_todays_format_still_load():
    stored = {"arch": "unet_film", "preset": "tiny", "obs": "image", "context": 3, "past": "short:2", "min_context": 1,
              "resnet_width": 8, "keypoints": 32, "feature_dim": 64, "crop_shape": None, "down_dims": [32, 64, 128],
              "kernel_size": 5, "n_groups": 8, "step_embed_dim": 32, "token_dim": 32, "attn_heads": 4, "ff_mult": 4,
              "dit_dim": 64, "dit_layers": 2, "dit_heads": 4, "num_train_timesteps": 100, "num_inference_steps": 10,
              "beta_schedule": "squaredcos_cap_v2", "prediction_type": "epsilon", "norm_min_half": 0.05,
              "n_action_steps": 8, "trunk_stride": 16, "state_aux": 0.5}
    cfg = policy_config_from_dict(stored)
    assert dataclasses.asdict(cfg) == stored and cfg.resolved() == cfg
    older = {k: v for k, v in stored.items()
             if k not in ("norm_min_half", "prediction_type", "trunk_stride", "state_aux")}
    assert policy_config_from_dict(older).norm_min_half == 0.0  # before the normaliser floor: plain min-max
    assert policy_config_from_dict(older).trunk_stride == 32  # before the option: the standard ResNet
    assert policy_config_from_dict(older).state_aux == 0.0  # before the auxiliary state loss: none
    with pytest.raises(ConfigError, match="unknown key"):
        policy_config_from_dict({**stored, "archh": "dit"})


def _dry(capsys, *argv):
    assert train_mod.run(_parser().parse_args(["--dry-run", *argv])) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_dry_run_reads_dims_from_the_registry_so_a_plugin_task_works(capsys):
    name = "push-return-dry-run-plugin"
    lcdp.envs.TASKS.register(dataclasses.replace(lcdp.envs.TASKS["push-return"], name=name))
    try:
        plugin = _dry(capsys, "--task", name, "--obs", "state")
    finally:
        lcdp.envs.TASKS.unregister(name)
    assert plugin == _dry(capsys, "--task", "push-return", "--obs", "state")
    grasp = _dry(capsys, "--task", "grasp-return", "--obs", "state")  # its state size comes from the scene
    assert grasp["encoder_params"] == 0 and grasp["denoiser_params"] != plugin["denoiser_params"]
    assert train_mod.run(_parser().parse_args(["--dry-run"])) == 2
    assert "task registry" in capsys.readouterr().err
