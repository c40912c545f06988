"""The scripted experts behind the policy-system interface (`--policy expert`).

Same ports as `DiffusionPolicySystem` where the expert needs them (it reads the privileged
`state`), an `action` output, and an update at the policy rate; the expert object itself (a phase
machine) lives in the context as abstract state, so each context carries its own expert.
"""

from __future__ import annotations

import copy

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem


class ExpertPolicySystem(LeafSystem):
    def __init__(self, expert, *, state_dim: int, action_dim: int, period: float):
        super().__init__()
        self._expert_prototype = expert
        self._action_dim = action_dim
        self.DeclareVectorInputPort("state", state_dim)
        self._expert_index = self.DeclareAbstractState(AbstractValue.Make(copy.deepcopy(expert)))
        self._action_index = self.DeclareDiscreteState(action_dim)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)
        # A state output port is computed without calling back into Python at every plant step.
        self.DeclareStateOutputPort("action", self._action_index)

    def reset_trial(self, context, *, seed: int, initial_condition, initial_action) -> None:
        expert = copy.deepcopy(self._expert_prototype)
        expert.reset(initial_condition, np.random.default_rng([seed, 1]))
        context.get_mutable_abstract_state(self._expert_index).set_value(expert)
        context.get_mutable_discrete_state(self._action_index).SetFromVector(initial_action)

    def invalid_actions(self, context) -> int:
        return 0

    def _update(self, context, state) -> None:
        expert = state.get_mutable_abstract_state(self._expert_index).get_mutable_value()
        action = expert.act({"state": np.asarray(self.get_input_port(0).Eval(context))})
        state.get_mutable_discrete_state(self._action_index).SetFromVector(np.asarray(action, dtype=float))
