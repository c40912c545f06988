"""Policies written outside lcdp, in the evaluation loop: `--policy py:MODULE:FACTORY` and `--policy remote:HOST:PORT`.

An external policy is an object with `reset()` and `act(obs)`: `obs` is the observation dict the
Gymnasium environment gives (`lcdp.envs.benchmark`; its `obs_type` attribute picks the type, default
"state"), and `act` returns an action chunk, a (k, action_dim) array with k >= 1 (one action of shape
(action_dim,) counts as k = 1), whose k actions run, one per policy tick, before the next call.
`FACTORY()` makes one such object in each process that runs trials (spawned workers import MODULE
themselves: it must be importable there, e.g. from the current folder or PYTHONPATH).

`ExternalPolicySystem` puts either kind in the closed loop `lcdp eval` builds for its own policies,
so external policies get the same trials, records, metrics, resume, shards and workers. An action chunk
of the wrong shape or with non-finite entries ends its trial with `invalid_action` (the record says
why); a remote server that cannot be reached, is too slow or answers garbage stops the evaluation
(`runner.StopEvaluation`): no record is written for the trial it interrupted.
"""

from __future__ import annotations

import importlib
import os
import sys

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageRgba8U

from lcdp.envs.benchmark import check_obs_type, gym_observation, needs_cameras
from lcdp.envs.scene import rgb


def load_factory(target: str):
    """The FACTORY that "MODULE:FACTORY" names (the current folder is searched too, as `python -m` does)."""
    module, _, attr = target.partition(":")
    if not module or not attr:
        raise ValueError(f"--policy py:{target}: expected py:MODULE:FACTORY")
    if os.getcwd() not in sys.path:
        sys.path.append(os.getcwd())
    try:
        obj = importlib.import_module(module)
    except ImportError as err:
        raise ValueError(f"--policy py:{target}: cannot import {module!r} ({err})") from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"--policy py:{target}: {module!r} has no {attr!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise ValueError(f"--policy py:{target}: {attr!r} is not callable")
    return obj


class PyPolicy:
    """FACTORY()'s object behind the interface the system calls (`reset(seed, mode)`, `act(obs)`)."""

    def __init__(self, target: str):
        self.policy = load_factory(target)()
        for method in ("reset", "act"):
            if not callable(getattr(self.policy, method, None)):
                raise ValueError(f"--policy py:{target}: the factory's {type(self.policy).__name__} has no "
                                 f"{method}() method")
        self.obs_type = check_obs_type(getattr(self.policy, "obs_type", "state"))
        self.name = target

    def reset(self, *, seed: int, mode: str) -> None:
        self.policy.reset()

    def act(self, obs: dict, step: int):
        return self.policy.act(obs)


def make_client(spec, task_spec):
    """The external policy a PolicySpec of kind py or remote names, ready for trials on `task_spec`."""
    if spec.kind == "py":
        return PyPolicy(spec.target)
    from lcdp.eval.remote import RemotePolicy

    return RemotePolicy(spec.target, task_spec, timeout=spec.timeout)


def check_chunk(chunk, action_dim: int) -> tuple[np.ndarray | None, str | None]:
    """(the chunk as k x action_dim float64, None) or (None, why it cannot be executed)."""
    try:
        array = np.asarray(chunk, dtype=float)
    except (TypeError, ValueError) as err:
        return None, f"the policy returned {type(chunk).__name__}, not an action array ({err})"
    if array.ndim == 1:
        array = array[None]
    if array.ndim != 2 or array.shape[0] < 1 or array.shape[1] != action_dim:
        return None, f"the action chunk has shape {np.shape(chunk)}, expected (k, {action_dim}) with k >= 1"
    if not np.all(np.isfinite(array)):
        return None, "the action chunk has non-finite entries"
    return array, None


class ExternalPolicySystem(LeafSystem):
    """An external policy at the policy rate: inputs `proprio`, `state` (and the cameras' images when
    its observation type shows pixels), output `action` (held in discrete state, as the expert's)."""

    def __init__(self, client, *, spec, period: float, tick_offset: float = 0.0):
        super().__init__()
        self.client = client
        self.obs_type = client.obs_type
        self.cameras = tuple(spec.cameras)
        self.action_dim = int(spec.dims["action"])
        self._vectors = {key: self.DeclareVectorInputPort(key, spec.dims[key]) for key in ("proprio", "state")}
        self._images = {}
        if needs_cameras(self.obs_type):
            for camera in self.cameras:
                key = f"{camera}_image"
                self._images[key] = self.DeclareAbstractInputPort(key, AbstractValue.Make(ImageRgba8U()))
        self._action = self.DeclareDiscreteState(self.action_dim)
        self.DeclarePeriodicDiscreteUpdateEvent(period, tick_offset, self._update)
        self.DeclareStateOutputPort("action", self._action)
        self._queue: list[np.ndarray] = []
        self._step = 0
        self._invalid = 0
        self.last_error: str | None = None

    def reset_trial(self, context, *, seed: int, initial_condition, initial_action) -> None:
        self._queue, self._step, self._invalid, self.last_error = [], 0, 0, None
        self.client.reset(seed=int(seed), mode=str(initial_condition.mode))
        context.get_mutable_discrete_state(self._action).SetFromVector(np.asarray(initial_action, dtype=float))

    def invalid_actions(self, context) -> int:
        return self._invalid

    def _observation(self, context) -> dict:
        obs = {key: np.asarray(port.Eval(context), dtype=np.float32) for key, port in self._vectors.items()}
        obs.update({key: rgb(port.Eval(context)) for key, port in self._images.items()})
        return gym_observation(obs, self.obs_type, self.cameras)

    def _update(self, context, discrete_state) -> None:
        if not self._queue:
            chunk, why = check_chunk(self.client.act(self._observation(context), self._step), self.action_dim)
            if chunk is None:
                self._invalid += 1  # hold the previous action; the runner ends the trial
                self.last_error = f"step {self._step}: {why}"
                return
            self._queue = list(chunk)
        self._step += 1
        discrete_state.get_mutable_vector(self._action).SetFromVector(self._queue.pop(0))
