"""GravityCompensation: the arm's gravity torques as feed-forward for its PD actuators."""

from __future__ import annotations

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.systems.framework import BasicVector, Context, InputPort, LeafSystem, OutputPort


class GravityCompensation(LeafSystem):
    """plant_state (the plant's [q; v]) → actuation (the arm's actuators), u = −τ_g(q) on the arm.

    The plant's PD actuators add the actuation input as feed-forward: u = Kp(q_d − q) + Kd(v_d − v) + u_ff,
    clamped to the effort limits. Cancelling gravity (the arm's and the gripper's, with the object the
    fingers hold left out) lets moderate gains track a trajectory to a fraction of a degree.
    """

    def __init__(self, plant: MultibodyPlant, arm: ModelInstanceIndex):
        super().__init__()
        self._plant, self._arm = plant, arm
        self._plant_context = plant.CreateDefaultContext()
        self._columns = self._actuated_velocity_indices()
        self._q = plant.GetPositions(self._plant_context)
        self._jointed = self._jointed_position_indices()
        self.DeclareVectorInputPort("plant_state", plant.num_multibody_states())
        self.DeclareVectorOutputPort("actuation", plant.num_actuated_dofs(arm), self._calc)

    def get_plant_state_input_port(self) -> InputPort:
        return self.GetInputPort("plant_state")

    def get_actuation_output_port(self) -> OutputPort:
        return self.GetOutputPort("actuation")

    def _actuated_velocity_indices(self) -> np.ndarray:
        plant, arm = self._plant, self._arm
        actuators = [plant.get_joint_actuator(i) for i in plant.GetJointActuatorIndices(arm)]
        return np.array([a.joint().velocity_start() for a in actuators], dtype=int)

    def _jointed_position_indices(self) -> np.ndarray:
        """The positions of every joint but the free bodies' (loose objects exert no force on the arm)."""
        free = [np.arange(b.floating_positions_start(), b.floating_positions_start() + 7)
                for b in (self._plant.get_body(i) for i in self._plant.GetFloatingBaseBodies())]
        return np.setdiff1d(np.arange(self._plant.num_positions()), np.concatenate([np.zeros(0, int), *free]))

    def _calc(self, context: Context, output: BasicVector) -> None:
        """τ_g at the robot's joint positions; a RuntimeError (not Drake's process abort) if they are not finite."""
        self._q[self._jointed] = self.get_plant_state_input_port().Eval(context)[self._jointed]
        if not np.isfinite(self._q).all():
            raise RuntimeError("GravityCompensation: the robot's joint positions are not finite (the simulation diverged)")
        self._plant.SetPositions(self._plant_context, self._q)
        tau_g = self._plant.CalcGravityGeneralizedForces(self._plant_context)
        output.SetFromVector(-tau_g[self._columns])
