"""The OpenSim plant backend: the paper's musculoskeletal leg as the simulated "truth".

:class:`OpenSimPlant` has the interface of :class:`exo_plant_sim.plant.Plant` (``x``,
``step(u)``, ``applied``, ``k``, ``t``, ``saturation_count``, ``limit_count``, ``reset``,
``config.dt``), so the offline loop and the plant node drive either without knowing which.

How the model is turned into a 2-DOF swinging leg (:func:`build_model`):

1. Every joint whose coordinates are all other than the two kept ones (``hip_flexion_r``,
   ``knee_angle_r``) becomes a weld, at the model's default pose: pelvis fixed to the ground
   (upright, at its default height), trunk and left leg rigid, right ankle at 0. A coordinate
   that shares a joint with a kept one would be locked instead (none does in the shipped model).
2. Muscles: ``remove`` deletes them all; ``passive`` keeps the muscles that attach to a body
   moved by the two kept joints (the right-leg ones), with zero excitation, their activation at
   its floor (``minimum_activation``) and fibres equilibrated at every reset, so only their
   passive and residual forces act.
3. A ``CoordinateActuator`` (optimal force 1, so control = generalised force in N·m) on each kept
   coordinate, driven by a ``PrescribedController`` holding one ``Constant`` per actuator. Each
   :meth:`OpenSimPlant.step` sets the two constants and integrates exactly one period T with
   them held (OpenSim ``Manager``, Runge–Kutta–Merson, error control ``accuracy``).
4. Optional joint viscous damping and stiffness (``SpringGeneralizedForce``), as the two-link
   plant's ``damping`` and ``stiffness``.

Joint convention (math.md §1): the plant's state is ours, not OpenSim's. The mapping is made in
one place, :data:`COORDINATE_MAP`, and applied by :func:`to_opensim` / :func:`from_opensim`:
q1 = ``hip_flexion_r`` (+ = flexion = thigh forward; with the pelvis welded upright it is the
thigh's angle from the downward vertical) and q2 = −``knee_angle_r`` (OpenSim's knee angle is
negative in flexion, range −120°…+10°). The same signs map velocities and torques (a diagonal
±1 change of coordinates maps generalised forces by the same signs). The angles are the model's
joint coordinates; the small geometric offsets of its segments (moving knee centre, forward
foot) are left in the dynamics, where they belong: :mod:`exo_plant_sim.opensim_equivalent`
reports them.

``opensim`` (the optional extra ``pip install '.[opensim]'``) is imported only when a model is
built, so importing this module, and building an :class:`OpenSimPlantConfig`, work without it.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from exo_afoftsmc.base import validation as v
from exo_afoftsmc.base.errors import InputError, SimulationError
from exo_plant_sim.disturbance import Disturbance, DisturbanceConfig
from exo_plant_sim.plant import Limits, PlantBase, check_limits

#: The model shipped with the package (OpenSim's Gait10dof18musc scaled to subject01; see
#: data/README.md for its source and CC BY 3.0 credit).
DEFAULT_MODEL = Path(__file__).resolve().parent / "data" / "gait10dof18musc_subject01.osim"

MUSCLE_MODES = ("remove", "passive")

#: The one place where OpenSim's coordinates meet our joint convention: (OpenSim coordinate,
#: sign) for q1 (hip) and q2 (knee), so that ours = sign · OpenSim's for angles, speeds and
#: generalised forces alike.
COORDINATE_MAP: tuple[tuple[str, float], tuple[str, float]] = (
    ("hip_flexion_r", +1.0),
    ("knee_angle_r", -1.0),
)
_SIGNS = np.array([sign for _, sign in COORDINATE_MAP])
COORDINATES = tuple(name for name, _ in COORDINATE_MAP)
ACTUATORS = tuple(f"exo_torque_{name}" for name in COORDINATES)
CONTROLLER_NAME = "exo_torque_controller"

INSTALL_HINT = "pip install 'opensim==4.6' (or the project's extra: pip install '.[opensim]')"


def to_opensim(values: np.ndarray) -> np.ndarray:
    """Our (hip, knee) angles, speeds or torques → OpenSim's (hip_flexion_r, knee_angle_r)."""
    return _SIGNS * np.asarray(values, dtype=float)


def from_opensim(values: np.ndarray) -> np.ndarray:
    """OpenSim's (hip_flexion_r, knee_angle_r) values → ours (the map is its own inverse)."""
    return _SIGNS * np.asarray(values, dtype=float)


#: Variables that ``import opensim`` rewrites in os.environ (on Linux it sets LD_LIBRARY_PATH
#: to its PATH, dropping the ROS wheels' library directories): restored after the import, or
#: every ROS process started later from this one (tests, exo_experiment) would fail to load rclpy.
_ENV_TOUCHED_BY_OPENSIM = ("PATH", "LD_LIBRARY_PATH", "DYLD_LIBRARY_PATH")


def import_opensim() -> ModuleType:
    """The ``opensim`` module, imported with the process environment left as it was, its log
    quietened to errors (the model's display meshes are not shipped, and OpenSim warns about
    each); InputError with the install command if it is missing. Use this, not a bare
    ``import opensim``."""
    saved = {name: os.environ.get(name) for name in _ENV_TOUCHED_BY_OPENSIM}
    try:
        import opensim
    except ImportError as exc:
        raise InputError("model", f"the OpenSim plant needs the opensim package ({exc}); "
                         f"install it with: {INSTALL_HINT}") from None
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
    opensim.Logger.setLevelString("error")
    return opensim


@dataclass(frozen=True)
class OpenSimPlantConfig:
    """The OpenSim plant's parameters. ``dt``, ``torque_limit``, ``joint_lower``/``joint_upper``
    (hard stops, rad, our convention), ``disturbance``, ``damping`` and ``stiffness`` mean what
    they mean for the two-link :class:`~exo_plant_sim.plant.PlantConfig`; ``model_file`` is the
    ``.osim`` file, ``muscles`` one of :data:`MUSCLE_MODES`, ``accuracy`` the integrator's
    relative error tolerance per step."""

    model_file: str = str(DEFAULT_MODEL)
    muscles: str = "remove"
    accuracy: float = 1e-7
    dt: float = 0.001
    torque_limit: tuple[float, float] = (math.inf, math.inf)
    joint_lower: tuple[float, float] = (-0.70, -0.10)
    joint_upper: tuple[float, float] = (2.10, 2.40)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    damping: tuple[float, float] = (0.0, 0.0)
    stiffness: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if not isinstance(self.model_file, str) or not self.model_file:
            raise v.ParameterError("opensim.model_file", "a path to an .osim file",
                                   self.model_file)
        v.one_of("opensim.muscles", self.muscles, MUSCLE_MODES)
        v.positive("opensim.accuracy", self.accuracy)
        v.positive("dt", self.dt)
        check_limits(self.torque_limit, self.joint_lower, self.joint_upper)
        for name in ("damping", "stiffness"):
            arr = v.per_joint(name, getattr(self, name))
            if np.any(arr < 0) or not np.all(np.isfinite(arr)):
                raise v.ParameterError(name, "every entry finite and >= 0", getattr(self, name))
            object.__setattr__(self, name, (float(arr[0]), float(arr[1])))


# ------------------------------------------------------------------ building the model

def joint_tree(model: Any) -> tuple[dict[str, list[str]], dict[str, Any]]:
    """(parent body → child bodies, coordinate name → its joint) of a finalised model."""
    children: dict[str, list[str]] = {}
    joint_of: dict[str, Any] = {}
    joints = model.getJointSet()
    for i in range(joints.getSize()):
        joint = joints.get(i)
        parent = joint.getParentFrame().findBaseFrame().getName()
        child = child_body(joint)
        children.setdefault(parent, []).append(child)
        for c in range(joint.numCoordinates()):
            joint_of[joint.get_coordinates(c).getName()] = joint
    return children, joint_of


def child_body(joint: Any) -> str:
    return joint.getChildFrame().findBaseFrame().getName()


def descendants(children: dict[str, list[str]], roots: list[str]) -> list[str]:
    """The ``roots`` and every body distal to them, in the order a depth-first walk meets them."""
    out: list[str] = []
    todo = list(roots)
    while todo:
        body = todo.pop()
        if body not in out:
            out.append(body)
            todo.extend(children.get(body, []))
    return out


def moving_bodies(model: Any) -> set[str]:
    """Bodies moved by the two kept coordinates: the child of each kept joint, and everything
    distal to it (for the shipped model femur_r, tibia_r, talus_r, calcn_r, toes_r)."""
    children, joint_of = joint_tree(model)
    return set(descendants(children, [child_body(joint_of[name]) for name in COORDINATES]))


def _muscle_bodies(muscle: Any) -> set[str]:
    points = muscle.getGeometryPath().getPathPointSet()
    return {points.get(i).getParentFrame().findBaseFrame().getName()
            for i in range(points.getSize())}


@dataclass
class BuiltModel:
    """An initialised 2-DOF model: the OpenSim objects the plant steps."""

    model: Any
    state: Any
    coordinates: tuple[Any, Any]     # hip_flexion_r, knee_angle_r
    controls: tuple[Any, Any]        # the two Constant functions the controller holds
    muscles: tuple[str, ...]         # kept muscles (empty when removed)
    welded: tuple[str, ...]          # joints replaced by welds
    locked: tuple[str, ...]          # coordinates locked (sharing a joint with a kept one)


def build_model(config: OpenSimPlantConfig) -> BuiltModel:
    """Load ``config.model_file`` and make it the 2-DOF plant (module docstring, steps 1-4)."""
    osim = import_opensim()
    path = Path(config.model_file)
    if not path.is_file():
        raise InputError("opensim.model_file", f"no such model file: {path}")
    try:
        source = osim.Model(str(path))
        source.finalizeConnections()
    except RuntimeError as exc:
        raise InputError(str(path), f"OpenSim cannot load the model: {exc}") from None
    coords = source.getCoordinateSet()
    missing = [name for name in COORDINATES if not coords.contains(name)]
    if missing:
        names = [coords.get(i).getName() for i in range(coords.getSize())]
        raise InputError(str(path), f"the model lacks coordinate(s) {', '.join(missing)} "
                         f"(it has: {', '.join(names)})")

    _, joint_of = joint_tree(source)
    kept_joints = {joint_of[name].getName() for name in COORDINATES}
    welds: list[str] = []
    locked: list[str] = []
    joints = source.getJointSet()
    for i in range(joints.getSize()):
        joint = joints.get(i)
        names = [joint.get_coordinates(c).getName() for c in range(joint.numCoordinates())]
        if not names:
            continue
        if joint.getName() in kept_joints:
            locked += [n for n in names if n not in COORDINATES]
        else:
            welds.append(joint.getName())

    kept_muscles: list[str] = []
    if config.muscles == "passive":
        moving = moving_bodies(source)
        forces = source.updForceSet()
        drop: list[str] = []
        muscle = None
        for i in range(forces.getSize()):
            muscle = osim.Muscle.safeDownCast(forces.get(i))
            if muscle is not None:
                (kept_muscles if _muscle_bodies(muscle) & moving else drop).append(
                    muscle.getName())
        del muscle
        for name in drop:   # by name, all handles to the removed muscles dropped first
            forces.remove(forces.getIndex(name))

    processor = osim.ModelProcessor(source)
    if config.muscles == "remove":
        # Muscle removal must come before the welds (the reverse order fails in process()).
        processor.append(osim.ModOpRemoveMuscles())
    to_weld = osim.StdVectorString()
    for name in welds:
        to_weld.append(name)
    processor.append(osim.ModOpReplaceJointsWithWelds(to_weld))
    model = processor.process()
    model.setName(f"{model.getName()}_exo_2dof")

    for name in locked:
        model.getCoordinateSet().get(name).setDefaultLocked(True)
    controller = osim.PrescribedController()
    controller.setName(CONTROLLER_NAME)
    for coord, actuator_name in zip(COORDINATES, ACTUATORS):
        actuator = osim.CoordinateActuator(coord)
        actuator.setName(actuator_name)
        actuator.setOptimalForce(1.0)
        actuator.setMinControl(-math.inf)
        actuator.setMaxControl(math.inf)
        model.addForce(actuator)
        controller.addActuator(actuator)
        controller.prescribeControlForActuator(actuator_name, osim.Constant(0.0))
    model.addController(controller)
    for j, coord in enumerate(COORDINATES):
        if config.damping[j] > 0.0 or config.stiffness[j] > 0.0:
            spring = osim.SpringGeneralizedForce(coord)
            spring.setName(f"exo_passive_{coord}")
            spring.setStiffness(config.stiffness[j])   # about 0, so sign-free under the map
            spring.setRestLength(0.0)
            spring.setViscosity(config.damping[j])
            model.addForce(spring)
    for name in kept_muscles:
        muscle = model.getMuscles().get(name)
        floor = _minimum_activation(osim, muscle)
        if floor is not None:
            _set_default_activation(osim, muscle, floor)

    state = model.initSystem()
    functions = osim.PrescribedController.safeDownCast(
        model.getControllerSet().get(CONTROLLER_NAME)).get_ControlFunctions()
    controls = tuple(osim.Constant.safeDownCast(functions.get(i))
                     for i in range(functions.getSize()))
    coordinates = tuple(model.getCoordinateSet().get(name) for name in COORDINATES)
    return BuiltModel(model, state, coordinates, controls, tuple(kept_muscles), tuple(welds),
                      tuple(locked))


def _minimum_activation(osim: ModuleType, muscle: Any) -> float | None:
    millard = osim.Millard2012EquilibriumMuscle.safeDownCast(muscle)
    if millard is not None:
        return float(millard.getMinimumActivation())
    thelen = osim.Thelen2003Muscle.safeDownCast(muscle)
    if thelen is not None:
        return float(thelen.getMinimumActivation())
    return None


def _set_default_activation(osim: ModuleType, muscle: Any, value: float) -> None:
    for cls in (osim.Millard2012EquilibriumMuscle, osim.Thelen2003Muscle):
        typed = cls.safeDownCast(muscle)
        if typed is not None:
            typed.setDefaultActivation(value)
            return


# ------------------------------------------------------------------ the plant

class OpenSimPlant(PlantBase):
    """``x = plant.step(u)``: saturate u, add τ_d(k), integrate one period T in OpenSim with the
    torque held, apply hard stops. State and torques are in our joint convention.

    ``dyn`` is None: there is no closed-form LegDynamics for this plant. :meth:`mass_matrix`,
    :meth:`gravity` and :meth:`energy` give the model's own M(q), G(q) and energy instead.
    """

    dyn = None

    def __init__(self, config: OpenSimPlantConfig = OpenSimPlantConfig(),
                 x0: np.ndarray | None = None) -> None:
        self.config = config
        self.osim = import_opensim()
        self.built = build_model(config)
        self.model = self.built.model
        self.disturbance = Disturbance(config.disturbance)
        self.limits = Limits(config.torque_limit, config.joint_lower, config.joint_upper)
        self._manager = None
        self.reset(np.zeros(4) if x0 is None else x0)

    # -------------------------------------------------------------- state
    def reset(self, x0: np.ndarray) -> None:
        x0 = self._restart(x0)
        self._set_controls(np.zeros(2))
        self._start(self.built.state, x0, 0.0)

    def _start(self, state: Any, x: np.ndarray, time: float) -> None:
        """Write ``x`` (ours) into ``state`` at ``time`` and (re)start the integrator there."""
        q, dq = to_opensim(x[:2]), to_opensim(x[2:])
        state.setTime(time)
        for coord, qi, dqi in zip(self.built.coordinates, q, dq):
            coord.setValue(state, float(qi), False)
            coord.setSpeedValue(state, float(dqi))
        self.model.assemble(state)
        if self.built.muscles:
            self.model.equilibrateMuscles(state)
        manager = self.osim.Manager(self.model)
        manager.setIntegratorMethod(self.osim.Manager.IntegratorMethod_RungeKuttaMerson)
        manager.setIntegratorAccuracy(self.config.accuracy)
        manager.setWriteToStorage(False)
        manager.setPerformAnalyses(False)
        manager.setRecordStatesTrajectory(False)
        manager.initialize(state)
        self._manager = manager
        self.x = self._read(manager.getState())

    def _read(self, state: Any) -> np.ndarray:
        hip, knee = self.built.coordinates
        q = from_opensim([hip.getValue(state), knee.getValue(state)])
        dq = from_opensim([hip.getSpeedValue(state), knee.getSpeedValue(state)])
        return np.concatenate([q, dq])

    def _set_controls(self, tau: np.ndarray) -> None:
        for function, value in zip(self.built.controls, to_opensim(tau)):
            function.setValue(float(value))

    # -------------------------------------------------------------- stepping
    def step(self, u: np.ndarray) -> np.ndarray:
        self.applied = self.limits.saturate(u)
        self.last_disturbance = self.disturbance.at(self.k, self.t)
        self._set_controls(self.applied + self.last_disturbance)
        try:
            state = self._manager.integrate((self.k + 1) * self.config.dt)
        except RuntimeError as exc:
            raise SimulationError(f"OpenSim integration failed at step {self.k}: {exc}") from None
        x = self._read(state)
        if not np.all(np.isfinite(x)):
            raise SimulationError(f"simulation diverged at step {self.k} (OpenSim state "
                                  f"{x.tolist()})")
        self.k += 1
        stopped = self.limits.stop(x)
        if stopped is not None:
            self._start(self.osim.State(state), stopped, self.k * self.config.dt)
        else:
            self.x = x
        return self.x

    # -------------------------------------------------------------- model quantities
    def _probe_state(self, q: np.ndarray, dq: np.ndarray | None = None) -> Any:
        state = self.osim.State(self._manager.getState())
        qo = to_opensim(q)
        dqo = to_opensim(np.zeros(2) if dq is None else dq)
        for coord, qi, dqi in zip(self.built.coordinates, qo, dqo):
            coord.setValue(state, float(qi), False)
            coord.setSpeedValue(state, float(dqi))
        return state

    def acceleration(self, x: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """q̈ (ours) of the model at state ``x`` under torque ``tau`` (no disturbance); the
        plant's own state and held torque are left as they were."""
        x = np.asarray(x, dtype=float)
        held = [f.getValue() for f in self.built.controls]
        try:
            self._set_controls(np.asarray(tau, dtype=float))
            state = self._probe_state(x[:2], x[2:])
            self.model.realizeAcceleration(state)
            hip, knee = self.built.coordinates
            return from_opensim([hip.getAccelerationValue(state),
                                 knee.getAccelerationValue(state)])
        finally:
            for function, value in zip(self.built.controls, held):
                function.setValue(value)

    def generalized_terms(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M(q), G(q)) of the model in our convention, from three accelerations at rest:
        q̈ = M⁻¹ (τ − G) is affine in τ (exact up to rounding; passive muscle forces, if kept,
        are lumped into G)."""
        x = np.concatenate([np.asarray(q, dtype=float), np.zeros(2)])
        a0 = self.acceleration(x, np.zeros(2))
        minv = np.column_stack([self.acceleration(x, e) - a0 for e in np.eye(2)])
        m = np.linalg.inv(minv)
        m = 0.5 * (m + m.T)
        return m, -m @ a0

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        return self.generalized_terms(q)[0]

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """G(q): the torque that holds the leg still at q (gravity, plus passive muscle
        forces when muscles are kept)."""
        return self.generalized_terms(q)[1]

    def energy(self) -> float:
        """Kinetic + gravitational potential energy of the model now [J] (any constant offset)."""
        state = self._manager.getState()
        self.model.realizeVelocity(state)
        return float(self.model.calcKineticEnergy(state) + self.model.calcPotentialEnergy(state))
