"""`lcdp sweep CONFIG --ray [ADDRESS]`: the sweep's cells as Ray tasks.

The datasets are generated first, on the driver, as without Ray. Each unfinished cell then becomes two
Ray tasks, each declaring what it needs so that Ray puts it on a node that has it free:
    training    `lcdp train --config`, `train.threads` CPUs (one when unset) and one GPU when the
                cluster has GPUs and the grid does not pin `train.train.device: cpu` (the training's
                `device: auto` then finds the GPU Ray assigned to it);
    evaluation  `lcdp eval` with the local process pool on that node, `eval.workers` CPUs (and a GPU
                when `eval.device` is cuda); Ray starts it when the cell's training task has returned.
All cells are submitted at once (`jobs` is not used): Ray runs as many side by side as the cluster's
resources allow. A task whose worker dies is run again (Ray's `max_retries`); training continues from
its latest checkpoint and evaluation from its trials.jsonl, as a re-run sweep does.

Files: every task reads and writes under the sweep's `out` folder (made absolute on the driver), so that
folder must be on a filesystem every node mounts at the same path (NFS, or a single machine); a node that
cannot see the dataset fails its cell with a message naming the node. Each evaluation task returns its
cell's result to the driver, which prints it as it arrives and writes the table (`collect`) at the end.
"""

from __future__ import annotations

import dataclasses
import socket
import time
from pathlib import Path

from lcdp.eval.experiments.sweep import (
    Cell, SweepConfig, cell_folder, collect, dataset_path, eval_cell, prepare, train_cell)
from lcdp.eval.metrics import format_rate
from lcdp.eval.ray_backend import MAX_RETRIES, connect, describe


def _train(config: SweepConfig, cell: Cell) -> str:
    data = dataset_path(config, cell.data)
    if not data.exists():
        raise RuntimeError(f"node {socket.gethostname()} cannot see {data}: the sweep's out folder must be on a "
                           "filesystem that every Ray node mounts at the same path")
    train_cell(config, cell)
    return cell.name


def _evaluate(_trained: str, config: SweepConfig, cell: Cell) -> dict:
    return eval_cell(config, cell)


def cell_resources(config: SweepConfig, cluster_gpus: float) -> tuple[dict, dict]:
    """The Ray resources of a cell's training task and of its evaluation task."""
    device = str(config.train.train.get("device") or "auto")
    if device.startswith("cuda") and not cluster_gpus:
        raise ValueError(f"sweep train.train.device is {device!r} but the Ray cluster has no GPU")
    if config.eval.device.startswith("cuda") and not cluster_gpus:
        raise ValueError(f"sweep eval.device is {config.eval.device!r} but the Ray cluster has no GPU")
    train = {"num_cpus": config.train.threads or 1, "num_gpus": 1 if cluster_gpus and device != "cpu" else 0}
    evaluate = {"num_cpus": config.eval.workers, "num_gpus": 1 if config.eval.device.startswith("cuda") else 0}
    return train, evaluate


def run_sweep_ray(config: SweepConfig, address: str | None, progress: bool = True) -> dict:
    started = time.time()
    config = dataclasses.replace(config, out=str(Path(config.out).resolve()))
    ray = connect(address)
    try:
        if progress:
            print(f"sweep: ray: {describe(ray)}", flush=True)
        todo = prepare(config, progress)
        train_res, eval_res = cell_resources(config, ray.cluster_resources().get("GPU", 0))
        train = ray.remote(_train).options(name="lcdp_train_cell", max_retries=MAX_RETRIES, **train_res)
        evaluate = ray.remote(_evaluate).options(name="lcdp_eval_cell", max_retries=MAX_RETRIES, **eval_res)
        pending = {}
        for cell in todo:
            cell_folder(config, cell).mkdir(parents=True, exist_ok=True)
            pending[evaluate.remote(train.remote(config, cell), config, cell)] = cell
        if progress and todo:
            print(f"sweep: {len(todo)} cells submitted (training: {train_res}, evaluation: {eval_res})", flush=True)
        done = 0
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            cell, result = pending.pop(ready[0]), ray.get(ready[0])
            done += 1
            if progress:
                print(f"sweep: cell {done}/{len(todo)} {cell.name}: task success "
                      f"{format_rate(result['metrics']['task_success'])}", flush=True)
    finally:
        ray.shutdown()
    return collect(config, time.time() - started)
