"""One definition per setting: an evaluation setting added to `EvalSettings` reaches `lcdp eval`, the
sweep's `eval:` section, the quickstarts and the sweep's command lines (a datagen setting: `lcdp datagen`,
the sweep's `data:` section and its datagen lines); one YAML loader refuses the same
mistakes with the same one-line message everywhere; the quickstart's overrides are the file's values
unless a flag changes them, and every change is recorded."""

import argparse
import dataclasses

import pytest
import yaml

from lcdp.datagen import cli as datagen_cli
from lcdp.datagen import settings as datagen_settings
from lcdp.eval import cli as eval_cli
from lcdp.eval import settings as eval_settings
from lcdp.eval.experiments import quickstart as qs
from lcdp.eval.experiments.sweep import SweepConfig, cells, datagen_command, dataset_path, eval_command
from lcdp.policy.config import RunConfig
from lcdp.settings import ConfigError, knob


@dataclasses.dataclass
class WithWarmStarts(eval_settings.EvalSettings):
    warm_starts: int = knob(0, "denoiser warm starts per replanning", flag=True, sweep=True)


def _eval_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser()
    eval_cli.add_arguments(parser)
    return parser


def test_a_setting_added_to_the_eval_settings_reaches_lcdp_eval_sweeps_and_quickstarts(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(eval_settings, "EvalSettings", WithWarmStarts)
    parser = _eval_parser()
    args = parser.parse_args(["push-return", "--policy", "expert", "--warm-starts", "3"])
    assert eval_cli.settings_of(args).warm_starts == 3
    assert parser.parse_args(["push-return"]).warm_starts == 0
    with pytest.raises(SystemExit):
        parser.parse_args(["push-return", "--help"])
    assert "--warm-starts WARM_STARTS denoiser warm starts per replanning [default: 0]" in " ".join(
        capsys.readouterr().out.split())

    base = {"task": "push-return", "out": str(tmp_path), "data": {"n": [2]},
            "train": {"obs": "state", "context": [2], "policy": {"preset": "tiny"}}}
    sweep = SweepConfig.from_dict({**base, "eval": {"trials": 4, "warm_starts": 2}})
    assert sweep.eval.warm_starts == 2
    cmd = eval_command(sweep, cells(sweep)[0])
    assert cmd[cmd.index("--warm-starts"):][:2] == ["--warm-starts", "2"]
    parsed = eval_cli.settings_of(parser.parse_args(cmd[1:]))  # the sweep's line, read back by `lcdp eval`
    assert (parsed.trials, parsed.warm_starts, parsed.select_trials) == (4, 2, sweep.eval.select_trials)
    assert "--warm-starts" not in eval_command(SweepConfig.from_dict(base), cells(SweepConfig.from_dict(base))[0])
    with pytest.raises(ValueError, match="eval.warm_starts: expected int"):
        SweepConfig.from_dict({**base, "eval": {"warm_starts": "many"}})

    shipped = yaml.safe_load(qs.quickstart_file("grasp-return", "state").read_text())
    shipped["eval"]["warm_starts"] = 5
    (tmp_path / "grasp-return.yaml").write_text(yaml.safe_dump(shipped))
    monkeypatch.setattr(qs, "QUICKSTARTS", tmp_path)
    quickstart = qs.configure(qs_args("--out", str(tmp_path / "run")))
    assert quickstart.sweep.eval.warm_starts == 5
    assert "--warm-starts" in eval_command(quickstart.sweep, cells(quickstart.sweep)[0])


def test_without_the_field_the_key_is_refused_naming_it_and_the_file(tmp_path):
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump({"task": "push-return", "out": str(tmp_path), "eval": {"warm_starts": 2}}))
    with pytest.raises(ValueError, match=rf"^{path}: eval: unknown key 'warm_starts' \(known: .*trials"):
        SweepConfig.load(path)
    with pytest.raises(SystemExit):
        _eval_parser().parse_args(["push-return", "--warm-starts", "3"])


def qs_args(*argv):
    parser = argparse.ArgumentParser()
    qs.add_arguments(parser)
    return parser.parse_args(list(argv))


@pytest.mark.parametrize("write, load, message", [
    (lambda p: {"policy": {"contxt": 4}}, RunConfig.from_yaml, r"{path}: policy: unknown key 'contxt' \(known: "),
    (lambda p: {"task": "push-return", "out": str(p), "data": {"m": [2]}}, SweepConfig.load,
     r"{path}: data: unknown key 'm' \(known: "),
    (lambda p: {"task": "push-return", "out": str(p), "quickstart": {"claim": []}}, qs.Quickstart.load,
     r"{path}: quickstart: unknown key 'claim' \(known: "),
    (lambda p: {"train": {"steps": "many"}}, RunConfig.from_yaml, r"{path}: train.steps: expected int"),
    (lambda p: {"task": "push-return", "out": str(p), "data": {"workers": "two"}}, SweepConfig.load,
     r"{path}: data.workers: expected int"),
    (lambda p: {"task": "push-return", "out": str(p), "eval": {"time_limit": "soon"}}, SweepConfig.load,
     r"{path}: eval.time_limit: expected a number"),
    (lambda p: {"task": "push-return", "out": str(p), "eval": {"trials": True}}, SweepConfig.load,
     r"{path}: eval.trials: expected int"),
])
def test_one_loader_refuses_unknown_keys_and_wrong_types_alike(tmp_path, write, load, message):
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(write(tmp_path)))
    with pytest.raises(ConfigError, match="^" + message.format(path=path)) as err:
        load(path)
    assert "\n" not in str(err.value)


def test_the_quickstart_keeps_the_files_batch_and_warmup_and_records_what_it_changes(monkeypatch, tmp_path):
    shipped = yaml.safe_load(qs.quickstart_file("grasp-return", "state").read_text())
    assert "batch" not in shipped["eval"]
    default = qs.configure(qs_args("--out", str(tmp_path / "a"))).sweep
    assert default.eval.batch == 25 and default.overrides == {"out": str(tmp_path / "a"), "eval.batch": 25}

    shipped["eval"]["batch"] = 7
    del shipped["train"]["train"]["warmup_steps"]
    (tmp_path / "grasp-return.yaml").write_text(yaml.safe_dump(shipped))
    monkeypatch.setattr(qs, "QUICKSTARTS", tmp_path)
    sweep = qs.configure(qs_args("--trials", "40", "--steps", "5000", "--out", str(tmp_path / "b"))).sweep
    assert sweep.eval.batch == 7 and "eval.batch" not in sweep.overrides  # the file's value stands
    train = RunConfig.from_dict({"train": dict(sweep.train.train)}).train
    assert train.warmup_steps == 500  # TrainConfig's default (under a fifth of the run), not a hidden 100
    assert sweep.overrides == {"out": str(tmp_path / "b"), "train.train.steps": 5000,
                               "train.train.warmup_steps": 500, "train.train.val_every": 2500, "eval.trials": 40}


def test_the_sweep_records_the_overrides_in_its_config(tmp_path, monkeypatch):
    from lcdp.eval.experiments import sweep as sweep_module

    monkeypatch.setattr(sweep_module, "run_logged", lambda cmd, log: None)
    monkeypatch.setattr(sweep_module, "units", lambda config: {})
    config = qs.configure(qs_args("--trials", "40", "--out", str(tmp_path))).sweep
    sweep_module.prepare(config, progress=False)
    recorded = yaml.safe_load((tmp_path / "sweep_config.yaml").read_text())
    assert recorded["overrides"] == {"out": str(tmp_path), "eval.trials": 40, "eval.batch": 10}
    assert recorded["eval"]["batch"] == 10 and recorded["eval"]["trials"] == 40



@dataclasses.dataclass
class WithPauses(datagen_settings.DatagenSettings):
    pause: float = knob(0.0, "seconds the expert waits at neutral", flag=True, sweep=True)


def test_a_datagen_setting_added_once_reaches_lcdp_datagen_and_the_sweeps_data_section(monkeypatch, tmp_path):
    monkeypatch.setattr(datagen_settings, "DatagenSettings", WithPauses)
    parser = argparse.ArgumentParser()
    datagen_cli.add_arguments(parser)
    args = parser.parse_args(["push-return", "--n", "2", "--pause", "1.5", "--no-images", "--out", str(tmp_path)])
    called = {}
    monkeypatch.setattr(datagen_cli, "generate", lambda task, n, out, **kw: called.update(task=task, n=n, **kw) or {})
    monkeypatch.setattr(datagen_cli, "print_summary", lambda summary: None)
    datagen_cli.run(args)
    assert called == {"task": "push-return", "n": 2, "seed": 0, "workers": 1, "execution_noise": 0.0,
                      "noise_tau": 0.5, "images": False, "pause": 1.5, "progress": True}

    base = {"task": "push-return", "out": str(tmp_path), "train": {"obs": "state", "context": [2]}}
    sweep = SweepConfig.from_dict({**base, "data": {"n": [2, 4], "images": False, "pause": 2}})
    assert sweep.data.pause == 2.0 and sweep.data.n == [2, 4]
    assert datagen_command(sweep, 4) == ["datagen", "push-return", "--n", "4", "--out", str(dataset_path(sweep, 4)),
                                         "--seed", "0", "--workers", "1", "--quiet", "--no-images", "--pause", "2"]
    with pytest.raises(ValueError, match="data.pause: expected a number"):
        SweepConfig.from_dict({**base, "data": {"pause": "later"}})
