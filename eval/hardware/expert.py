"""The scripted expert behind the hardware interface (`lcdp deploy --policy expert`).

`ExpertPolicySystem` (eval/expert_system.py) hands the expert only `state`; the grasp-and-return
expert also reads `proprio` (it plans each place from the brick-in-hand pose measured after the
lift). This subclass adds a `proprio` input and passes both; everything else is the parent's.
"""

from __future__ import annotations

import numpy as np

from lcdp.eval.expert_system import ExpertPolicySystem


class ArmExpertPolicySystem(ExpertPolicySystem):
    def __init__(self, expert, *, state_dim: int, action_dim: int, proprio_dim: int, period: float):
        super().__init__(expert, state_dim=state_dim, action_dim=action_dim, period=period)
        self.DeclareVectorInputPort("proprio", proprio_dim)

    def _update(self, context, state) -> None:
        expert = state.get_mutable_abstract_state(self._expert_index).get_mutable_value()
        obs = {"state": np.asarray(self.GetInputPort("state").Eval(context)),
               "proprio": np.asarray(self.GetInputPort("proprio").Eval(context))}
        action = expert.act(obs)
        state.get_mutable_discrete_state(self._action_index).SetFromVector(np.asarray(action, dtype=float))
