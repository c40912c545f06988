"""The scripted experts behind the policy-system interface (`--policy expert`).

Same shape as `DiffusionPolicySystem` where the expert needs it (it reads the privileged `state` and `proprio`),
an `action` output held in discrete state, and an update at the policy rate. Unlike the diffusion
policy system, the expert's phase machine is a Python object held by the system (one simulation
context per system, which is how the evaluator and deploy use it): the experts hold Drake handles
that cannot be copied into a context's abstract state.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem


class ExpertPolicySystem(LeafSystem):
    def __init__(self, make_expert, *, state_dim: int, proprio_dim: int, action_dim: int, period: float,
                 tick_offset: float = 0.0):
        """`make_expert()` returns a fresh expert (`reset(ic, rng)`, `act(obs)`) for each trial."""
        super().__init__()
        self._make_expert = make_expert
        self.expert = make_expert()
        self._state = self.DeclareVectorInputPort("state", state_dim)
        self._proprio = self.DeclareVectorInputPort("proprio", proprio_dim)
        self._action_index = self.DeclareDiscreteState(action_dim)
        self.DeclarePeriodicDiscreteUpdateEvent(period, tick_offset, self._update)
        # A state output port is computed without calling back into Python at every plant step.
        self.DeclareStateOutputPort("action", self._action_index)

    def reset_trial(self, context, *, seed: int, initial_condition, initial_action) -> None:
        self.expert = self._make_expert()
        self.expert.reset(initial_condition, np.random.default_rng([seed, 1]))
        context.get_mutable_discrete_state(self._action_index).SetFromVector(initial_action)

    def invalid_actions(self, context) -> int:
        return 0

    def _update(self, context, discrete_state) -> None:
        obs = {"state": np.asarray(self._state.Eval(context)), "proprio": np.asarray(self._proprio.Eval(context))}
        action = self.expert.act(obs)
        discrete_state.get_mutable_vector(self._action_index).SetFromVector(np.asarray(action, dtype=float))
