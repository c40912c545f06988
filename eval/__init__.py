"""lcdp.eval: closed-loop evaluation in simulation, and what is built on it.

    config.py       PolicySpec, EvalConfig (one evaluation, by keyword)
    policies.py     the policy systems a PolicySpec names (scripted expert, checkpoint)
    runner.py       ClosedLoop (scene + policy in one diagram), trial plans, run_lockstep
    workers.py      the process pool and each process's cached loops; run_trial, lockstep batches
    records.py      an evaluation folder's trials*.jsonl and summary files
    evaluate.py     one evaluation; best_of a run's checkpoints
    merge.py        `lcdp eval merge`: shards into one evaluation
    metrics.py      Wilson intervals and the three metrics; videos.py, expert_system.py
    cli.py          `lcdp eval TASK ...` / `lcdp eval merge ...`
    experiments/    sweep, quickstart, report
    bench/          `lcdp bench {sim,train,policy}`
    hardware/       `lcdp deploy` and `lcdp sim-robot` over Drake's LCM drivers
"""
