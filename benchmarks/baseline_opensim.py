"""Baseline 2 (optional): an OpenSim ``Millard2012EquilibriumMuscle`` driven through the same
prescribed-length protocols, for speed only (OpenSim's curves are its own, not Eqs 1-4).

The muscle (rat GM: ``F_o`` 11.5 N, optimal fibre length 14.2 mm, tendon slack length 30.8 mm, no
pennation, ``v_max`` 10 optimal lengths/s, activation 10 ms and deactivation 30 ms, resting
activation 0.005) spans a slider
joint whose coordinate is the MTC length, prescribed as a function of time; a
``PrescribedController`` gives the excitation. OpenSim works in SI units (m, N, s).

Simbody's integrator cannot step across a kink of a prescribed coordinate, and OpenSim copies a
prescribed function into the system when it is built. So each piece of constant MTC velocity and
constant stimulation gets its own ``LinearFunction`` and ``Constant``: the system is rebuilt
(``initSystem``), the previous piece's state values are copied in, and a new ``Manager`` is
initialised there. The state ``Manager.integrate`` returns is copied before it is reused, and the
integrator accuracy is set to 1e-6 (OpenSim's default is 1e-3).
"""

from __future__ import annotations

import itertools

import numpy as np
import opensim as osim
from baseline_scipy import breakpoints

#: Integrator accuracy (OpenSim's default is 1e-3).
ACCURACY = 1e-6
#: Rat GM constants in SI units: N, m, s.
MAX_ISOMETRIC_FORCE = 11.5
OPTIMAL_FIBER_LENGTH = 0.0142
TENDON_SLACK_LENGTH = 0.0308
MAX_CONTRACTION_VELOCITY = 10.0
ACTIVATION_TIME = 0.010
DEACTIVATION_TIME = 0.030
#: Minimum and initial activation: muscle_jax's resting active state ``Q_min``.
RESTING_ACTIVATION = 0.005


class MillardMTC:
    """A one-muscle OpenSim model whose MTC length and excitation are prescribed piece by piece."""

    def __init__(self):
        osim.Logger.setLevelString("error")
        model = osim.Model()
        model.setName("rat_gm_mtc")
        model.setGravity(osim.Vec3(0.0))
        body = osim.Body("insertion", 0.01, osim.Vec3(0.0), osim.Inertia(1e-6))
        model.addBody(body)
        joint = osim.SliderJoint("mtc", model.getGround(), body)
        self.coordinate = joint.updCoordinate()
        self.coordinate.setName("l_m")
        self.coordinate.setRangeMin(0.0)
        self.coordinate.setRangeMax(0.2)
        self.coordinate.setDefaultIsPrescribed(True)
        model.addJoint(joint)
        self.muscle = osim.Millard2012EquilibriumMuscle(
            "gm", MAX_ISOMETRIC_FORCE, OPTIMAL_FIBER_LENGTH, TENDON_SLACK_LENGTH, 0.0
        )
        self.muscle.setMaxContractionVelocity(MAX_CONTRACTION_VELOCITY)
        self.muscle.setActivationTimeConstant(ACTIVATION_TIME)
        self.muscle.setDeactivationTimeConstant(DEACTIVATION_TIME)
        self.muscle.setMinimumActivation(RESTING_ACTIVATION)
        self.muscle.setDefaultActivation(RESTING_ACTIVATION)
        self.muscle.addNewPathPoint("origin", model.getGround(), osim.Vec3(0.0))
        self.muscle.addNewPathPoint("insertion", body, osim.Vec3(0.0))
        model.addForce(self.muscle)
        self.controller = osim.PrescribedController()
        self.controller.addActuator(self.muscle)
        model.addController(self.controller)
        self.model = model

    def _piece(self, slope: float, intercept: float, excitation: float) -> osim.State:
        """Rebuild the system with MTC length ``intercept + slope t`` (m) and a constant
        excitation; returns its default state."""
        self.coordinate.setDefaultValue(intercept)
        self.coordinate.setPrescribedFunction(osim.LinearFunction(slope, intercept))
        self.controller.prescribeControlForActuator("gm", osim.Constant(excitation))
        return self.model.initSystem()

    def simulate(
        self,
        time_s: np.ndarray,
        l_m_m: np.ndarray,
        excitation: np.ndarray,
        *,
        trace: bool,
        accuracy: float = ACCURACY,
    ) -> np.ndarray:
        """Run one contraction: ``l_m_m`` (m) linear between the sample times ``time_s`` (s),
        ``excitation`` held from each sample. With ``trace`` the MTC (tendon) force (N) is read
        at every sample; without it only at the ends of the pieces (bare integration).
        ``accuracy``: the integrator's (default :data:`ACCURACY`)."""
        cuts = breakpoints(l_m_m, excitation)
        state = None
        forces = []
        for a, b in itertools.pairwise(cuts):
            t_a = float(time_s[a])
            slope = float((l_m_m[a + 1] - l_m_m[a]) / (time_s[a + 1] - time_s[a]))
            fresh = self._piece(slope, float(l_m_m[a]) - slope * t_a, float(excitation[a]))
            if state is None:
                fresh.setTime(t_a)
                self.model.equilibrateMuscles(fresh)
                self.model.realizeDynamics(fresh)
                forces.append(self.muscle.getTendonForce(fresh))
            else:
                fresh.setTime(t_a)
                fresh.setY(state.getY())
            manager = osim.Manager(self.model)
            manager.setIntegratorAccuracy(accuracy)
            manager.initialize(fresh)
            stops = time_s[a + 1 : b + 1] if trace else time_s[b : b + 1]
            for t in stops:
                state = osim.State(manager.integrate(float(t)))
                self.model.realizeDynamics(state)
                forces.append(self.muscle.getTendonForce(state))
        return np.asarray(forces)
