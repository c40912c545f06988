"""lcdp.eval: closed-loop evaluation in simulation, and what is built on it.

    settings.py     EvalSettings: every evaluation setting once (`lcdp eval` options, sweep `eval:` keys)
    config.py       PolicySpec, EvalConfig (one evaluation, by keyword; defaults from EvalSettings)
    policy_systems.py  the policy systems a PolicySpec names (scripted expert, checkpoint, external)
    external.py     `--policy py:MODULE:FACTORY` / `remote:HOST:PORT` as a policy system
    wire.py         the remote-policy protocol; remote.py its client, serve.py `lcdp serve`
    runner.py       ClosedLoop (scene + policy in one diagram), trial plans, run_lockstep
    workers.py      the process pool and each process's cached loops; run_trial, lockstep batches
    records.py      an evaluation folder's trials*.jsonl and summary files; steps.py the per-step logs
    evaluate.py     one evaluation; best_of a run's checkpoints; selection.py choosing one on other trials
    merge.py        `lcdp eval merge`: shards into one evaluation
    metrics.py      Wilson intervals, the three metrics, side independence; replicates.py training seeds
    compare.py      `lcdp compare`: two evaluations trial by trial (McNemar, Newcombe)
    cli.py          `lcdp eval TASK ...` / `lcdp eval merge ...`; dataset_cli.py `lcdp dataset ...`
    experiments/    sweep, quickstart, report, claims, side-cue
    bench/          `lcdp bench {sim,train,policy,gpu}`
    hardware/       `lcdp deploy` and `lcdp sim-robot` over Drake's LCM drivers
"""
