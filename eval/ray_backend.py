"""Trials on a Ray cluster: the pool `lcdp eval --ray [ADDRESS]` hands to `evaluate`.

`RayPool` has the local pool's interface (`submit(fn, *args)` -> a future with `.result()`,
`shutdown(cancel_futures=)`) plus `as_completed(futures)`, so `evaluate` drives it exactly as it drives
the process pool: the same trial functions (`workers.run_trial`, `workers.run_trials_lockstep`) run as
Ray tasks, and the driver appends each record to trials.jsonl when its task returns (`--resume`, shards
and the summary see no difference). A Ray worker process keeps its closed loops between tasks like a pool
process does, so the policy is loaded once per worker, not once per trial.

Fault tolerance is Ray's: a task whose worker process dies (killed, OOM, node lost) is run again,
up to `MAX_RETRIES` times, on another worker. Only the lost task re-runs: one trial, or one lockstep batch
with `--batch K`. Its record reaches the driver once, from the run that finished; an exception raised
by the trial code itself is not retried and stops the evaluation like it does locally.

Addresses: none ("--ray" alone) starts a private local Ray instance for this command; `auto` joins the
cluster `ray start` runs on this machine; `HOST:PORT` joins that cluster's head (GCS port).
"""

from __future__ import annotations

import os

MAX_RETRIES = 3  # re-runs of a task whose worker died
LOCAL = "local"

_threads_set = False


def import_ray():
    """The `ray` module, or a one-line error naming the extra to install."""
    try:
        import ray
    except ImportError:
        raise ValueError("--ray needs Ray: pip install 'lcdp[ray]' (or: pip install 'ray>=2.40')") from None
    return ray


def connect(address: str | None = None, *, num_cpus: int | None = None):
    """Initialise Ray in this process once: join the cluster at `address`, or (None, "" or "local") start
    a private instance on this machine, bound to the loopback interface. Returns the `ray` module."""
    local = not address or address == LOCAL
    if local:
        # Ray's single-machine mode (the one it uses on macOS and Windows): every service on 127.0.0.1.
        # Read when Ray is first imported, so it only applies to a process that has not imported it yet.
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    ray = import_ray()
    if ray.is_initialized():
        return ray
    if not local:
        _check_reachable(address)
    import logging

    kwargs = dict(include_dashboard=False, num_cpus=num_cpus) if local else {}
    try:
        ray.init(address=LOCAL if local else address, logging_level=logging.WARNING, **kwargs)
    except (ConnectionError, RuntimeError) as err:
        raise ValueError(f"--ray {address}: cannot reach a Ray cluster there ({err}); start one with "
                         "`ray start --head` or pass its HOST:PORT") from None
    except Exception as err:  # e.g. ray.exceptions.AuthenticationError
        raise ValueError(f"--ray {address}: {type(err).__name__}: {err}") from None
    return ray


def _check_reachable(address: str) -> None:
    """Fail at once, not after Ray's minutes of retries, when nothing listens at a HOST:PORT address."""
    import socket

    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or "://" in address:
        return  # `auto`, or a scheme Ray resolves itself
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as err:
        raise ValueError(f"--ray {address}: no Ray head answers there ({err.strerror or err}); start one with "
                         f"`ray start --head --port {port}` or pass the address it printed") from None


def describe(ray) -> str:
    res = ray.cluster_resources()
    nodes = sum(1 for n in ray.nodes() if n.get("Alive"))
    return f"{nodes} node(s), {int(res.get('CPU', 0))} CPUs, {int(res.get('GPU', 0))} GPUs"


def _call(fn, *args):
    """What a Ray task runs: `fn(*args)` in a worker set up like a pool process (one torch thread, one
    llvmpipe rendering thread), once per process."""
    global _threads_set
    if not _threads_set:
        os.environ.setdefault("LP_NUM_THREADS", "1")
        import torch

        torch.set_num_threads(1)
        _threads_set = True
    return fn(*args)


class RayFuture:
    def __init__(self, ray, ref):
        self._ray, self.ref = ray, ref

    def result(self):
        return self._ray.get(self.ref)

    def cancel(self) -> bool:
        try:
            self._ray.cancel(self.ref, force=True)
        except Exception:  # already finished, or its worker is gone
            return False
        return True


class RayPool:
    """Trial functions as Ray tasks, each declaring one CPU (and one GPU when the policy runs on CUDA)."""

    def __init__(self, address: str | None = None, *, device: str = "cpu", progress: bool = True):
        self._ray = connect(address)
        gpus = 1 if str(device).startswith("cuda") else 0
        if gpus and not self._ray.cluster_resources().get("GPU"):
            raise ValueError(f"--device {device}: the Ray cluster has no GPU (it has {describe(self._ray)})")
        self._task = self._ray.remote(_call).options(name="lcdp_trial", num_cpus=1, num_gpus=gpus,
                                                     max_retries=MAX_RETRIES, retry_exceptions=False)
        self._pending: list[RayFuture] = []
        if progress:
            print(f"ray: {describe(self._ray)}", flush=True)

    def submit(self, fn, *args) -> RayFuture:
        future = RayFuture(self._ray, self._task.remote(fn, *args))
        self._pending.append(future)
        return future

    def as_completed(self, futures):
        """The futures in the order their tasks finish."""
        waiting = {f.ref: f for f in futures}
        while waiting:
            ready, _ = self._ray.wait(list(waiting), num_returns=1)
            for ref in ready:
                future = waiting.pop(ref)
                self._pending.remove(future)
                yield future

    def shutdown(self, cancel_futures: bool = False) -> None:
        if cancel_futures:
            for future in self._pending:
                future.cancel()
        self._pending.clear()
        self._ray.shutdown()  # a private instance stops; a cluster only loses this driver
