"""The built-in quickstarts: every one loads as a valid sweep, overrides apply, claims judge metrics right."""

import argparse

import pytest

from lcdp.eval.experiments import quickstart as qs
from lcdp.eval.experiments.sweep import cell_run_config, cells, datagen_command
from lcdp.eval.metrics import rate


def _args(*argv):
    parser = argparse.ArgumentParser()
    qs.add_arguments(parser)
    return parser.parse_args(list(argv))


@pytest.mark.parametrize("path", sorted(qs.QUICKSTARTS.glob("*.yaml")), ids=lambda p: p.stem)
def test_every_built_in_quickstart_is_a_valid_sweep_with_claims_on_its_cells(path):
    quickstart = qs.Quickstart.load(path)
    names = [{"context": c.context, "data": c.data, "history": c.history, "arch": c.arch} for c in cells(quickstart.sweep)]
    assert quickstart.claims
    for claim in quickstart.claims:
        for selector in (claim.cell, claim.versus or claim.cell):
            assert sum(all(n.get(k) == v for k, v in selector.items()) for n in names) == 1, claim


def test_overrides_reach_every_cell_and_the_batch_follows_the_trials(tmp_path):
    quickstart = qs.configure(_args("--steps", "300", "--trials", "40", "--n", "12", "--out", str(tmp_path)))
    sweep = quickstart.sweep
    assert sweep.data.n == [12] and sweep.eval.trials == 40
    assert sweep.eval.batch == 10  # two lockstep chunks per worker
    for cell in cells(sweep):
        train = cell_run_config(sweep, cell).train
        assert train.steps == 300 and train.warmup_steps == 60 and train.val_every == 150
        assert train.out.startswith(str(tmp_path))


def test_bad_requests_are_refused_with_a_message():
    with pytest.raises(ValueError, match="no built-in quickstart for --task push-x"):
        qs.configure(_args("--task", "push-x"))
    with pytest.raises(ValueError, match="--trials must be at least 1"):
        qs.configure(_args("--trials", "0"))
    with pytest.raises(ValueError, match="--execution-noise must be a finite number >= 0"):
        qs.configure(_args("--task", "push-return", "--execution-noise", "-0.004"))


def test_push_return_demos_carry_execution_noise_and_the_flag_turns_it_off(tmp_path):
    sweep = qs.configure(_args("--task", "push-return", "--out", str(tmp_path))).sweep
    assert sweep.data.execution_noise == 0.008
    assert datagen_command(sweep, 48)[-3:] == ["--execution-noise", "0.008", "--no-images"]
    sweep = qs.configure(_args("--task", "push-return", "--execution-noise", "0", "--out", str(tmp_path))).sweep
    assert "--execution-noise" not in datagen_command(sweep, 48)


def test_claims_judge_rates_and_intervals():
    coin = {"contextual_success": rate(10, 20), "task_success": rate(17, 20)}
    assert qs.Claim(cell={}, metric="contextual_success", contains=0.5, says="").holds(coin)
    assert not qs.Claim(cell={}, metric="task_success", contains=0.5, says="").holds(coin)
    assert qs.Claim(cell={}, metric="task_success", at_least=0.85, says="").holds(coin)
    assert not qs.Claim(cell={}, metric="task_success", at_least=0.9, says="").holds(coin)
    undefined = {"contextual_success": rate(0, 0)}
    assert qs.Claim(cell={}, metric="contextual_success", contains=0.5, says="").holds(undefined)
    assert not qs.Claim(cell={}, metric="contextual_success", at_least=0.5, says="").holds(undefined)
    line = qs.Claim(cell={"context": 4}, metric="task_success", at_least=0.9, says="short").line(
        [{"context": 4, "metrics": coin}, {"context": 8, "metrics": coin}])
    assert line.endswith(": NO") and "17/20" in line
    with pytest.raises(ValueError, match="exactly one"):
        qs.Claim(cell={}, metric="task_success", says="x")


def test_a_claim_versus_another_cell_judges_the_difference():
    cells = [{"context": 2, "metrics": {"task_success": rate(12, 20)}},
             {"context": 20, "metrics": {"task_success": rate(7, 20)}}]
    drop = qs.Claim(cell={"context": 2}, versus={"context": 20}, metric="task_success", at_least=0.2, says="drop")
    assert drop.line(cells).endswith(": yes") and "12/20" in drop.line(cells) and "7/20" in drop.line(cells)
    assert not qs.Claim(cell={"context": 2}, versus={"context": 20}, metric="task_success", at_least=0.3,
                        says="").line(cells).endswith(": yes")
    assert qs.Claim(cell={"context": 20}, versus={"context": 2}, metric="task_success", at_least=-0.3,
                    says="").line(cells).endswith(": yes")
    assert "no single cell" in qs.Claim(cell={"context": 2}, versus={"context": 5}, metric="task_success",
                                        at_least=0.0, says="").line(cells)
    covered = [{**c, "coverage": {"n": 20, "score_mean": score}} for c, score in zip(cells, (0.61, 0.72))]
    score = qs.Claim(cell={"context": 20}, versus={"context": 2}, metric="coverage_score", at_least=0.1, says="s")
    assert score.line(covered).endswith("coverage score 0.720 (n = 20) vs 0.610 (n = 20) (difference >= 0.1): yes")
    assert "undefined" in score.line(cells) and score.line(cells).endswith(": NO")  # cells without coverage
    with pytest.raises(ValueError, match="needs at_least"):
        qs.Claim(cell={}, versus={}, metric="task_success", contains=0.5, says="x")


def test_the_image_quickstart_chains_a_frozen_cached_encoder_and_overrides_reach_every_stage(tmp_path):
    quickstart = qs.configure(_args("--obs", "image", "--steps", "300", "--out", str(tmp_path)))
    sweep = quickstart.sweep
    runs = {c.name: c for c in cells(sweep)}
    (source,) = [c for c in runs.values() if not c.evaluate]
    users = [c for c in runs.values() if c.evaluate]
    assert source.context == 2 and sorted(c.context for c in users) == [4, 48]
    assert qs.evaluated_contexts(sweep) == [4, 48] and sweep.data.images and sweep.eval.batch == 25
    first = cell_run_config(sweep, source)
    assert first.policy.obs == "image" and not first.train.freeze_encoder and first.train.steps == 300
    for cell in users:
        run = cell_run_config(sweep, cell)
        assert cell.encoder_from == source.name and run.train.freeze_encoder and run.train.embedding_cache
        assert run.train.encoder_from == str(tmp_path / "cells" / source.name / "train" / "checkpoints" / "latest")
        assert run.train.steps == 300 and run.train.val_every == 150
        assert run.policy.resolved().resnet_width == first.policy.resolved().resnet_width
    assert "not evaluated" in qs.stages(sweep) and "encoder frozen from encoder" in qs.stages(sweep)


def test_a_run_without_flags_gets_to_the_demos(tmp_path, monkeypatch):
    """`lcdp quickstart` with its defaults (no --workers) passes the checks and starts generating demos."""
    started = []

    def stop(cmd, log):
        started.append(cmd)
        raise RuntimeError("stopped at datagen")

    monkeypatch.setattr(qs, "run_logged", stop)
    with pytest.raises(RuntimeError, match="stopped at datagen"):
        qs.run(_args("--obs", "image", "--out", str(tmp_path)))
    assert started[0][:2] == ["datagen", "grasp-return"] and "--no-images" not in started[0]
