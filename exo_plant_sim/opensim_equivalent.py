"""The two-link equivalent of the OpenSim leg, compared with the controller's nominal model.

    python -m exo_plant_sim.opensim_equivalent [--model-file FILE] [--height H] [--mass M]

Extracts from the 2-DOF OpenSim plant (:mod:`exo_plant_sim.opensim_plant`, muscles removed)
the parameters of math.md §1: thigh (m1, l1, lc1, I1) and shank+foot (m2, l2, lc2, I2),
with the pose at q = 0 (pelvis welded upright, leg straight down), ground x forward, y up:

* m1, lc1, I1: the bodies moved by the hip but not by the knee (femur_r), their mass, the
  distance of their centre of mass from the hip centre, their inertia about that COM about
  the joint axis (z); m2, lc2, I2 likewise for everything distal to the knee (tibia, talus,
  calcaneus, toes: the ankle is welded) about the knee centre;
* l1: hip centre to knee centre (the knee centre moves with the knee angle: range given);
  l2: knee centre to ankle centre (not used by the dynamics).

It also reports what the two-link form leaves out (the angles by which the COMs and the knee
centre lie off the straight-down segment axes), and checks the extraction: the two-link
LegDynamics built from these parameters against OpenSim's own M(q) and G(q) over a grid of
poses, and the same for the controller's nominal model (LegParams.anthropometric()), which is
the model mismatch of the standard case ``opensim``. Prints Markdown (docs/opensim.md).
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass

import numpy as np

from exo_afoftsmc.base.dynamics import LegDynamics, LegParams
from exo_plant_sim.disturbance import DisturbanceConfig
from exo_plant_sim.opensim_plant import (COORDINATES, DEFAULT_MODEL, OpenSimPlant,
                                         OpenSimPlantConfig, child_body, descendants, joint_tree,
                                         to_opensim)

#: Poses (q1, q2) [rad] where M and G are compared: hip −0.4…1.0, knee 0…1.4 (gait's range).
GRID = [(q1, q2) for q1 in np.linspace(-0.4, 1.0, 8) for q2 in np.linspace(0.0, 1.4, 8)]


@dataclass(frozen=True)
class Equivalent:
    """The equivalent parameters and the geometry the two-link form cannot hold."""

    params: LegParams
    bodies_thigh: tuple[str, ...]
    bodies_shank: tuple[str, ...]
    l1_range: tuple[float, float]      # hip-knee distance over knee flexion 0…2 rad [m]
    thigh_com_angle: float             # COM1 off the straight-down axis, + forward [rad]
    knee_centre_angle: float           # knee centre off straight down from the hip [rad]
    shank_com_angle: float             # COM2 off straight down from the knee [rad]


def _vec(v) -> np.ndarray:
    return np.array([v.get(i) for i in range(3)])


def _body_in_ground(body, state) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, COM in ground, inertia about the COM in ground axes)."""
    com = _vec(body.findStationLocationInGround(state, body.getMassCenter()))
    inertia = body.getInertia()
    mo, pr = _vec(inertia.getMoments()), _vec(inertia.getProducts())
    i_body = np.array([[mo[0], pr[0], pr[1]], [pr[0], mo[1], pr[2]], [pr[1], pr[2], mo[2]]])
    rot = body.getTransformInGround(state).R()
    r = np.array([[rot.get(i, j) for j in range(3)] for i in range(3)])
    return float(body.getMass()), com, r @ i_body @ r.T


def _segment(bodies, state) -> tuple[float, np.ndarray, float]:
    """(mass, COM in ground, inertia about the COM about ground z) of rigidly joined bodies."""
    parts = [_body_in_ground(b, state) for b in bodies]
    mass = sum(m for m, _, _ in parts)
    com = sum(m * c for m, c, _ in parts) / mass
    izz = sum(i[2, 2] + m * ((c[0] - com[0]) ** 2 + (c[1] - com[1]) ** 2) for m, c, i in parts)
    return mass, com, float(izz)


def _down_angle(frm: np.ndarray, to: np.ndarray) -> float:
    """Angle of the vector frm→to from straight down, + forward (towards ground +x)."""
    d = to - frm
    return math.atan2(d[0], -d[1])


def equivalent(plant: OpenSimPlant) -> Equivalent:
    """Equivalent two-link parameters of ``plant`` (built with muscles removed)."""
    model = plant.model
    state = plant.osim.State(plant.built.state)
    hip_c, knee_c = plant.built.coordinates

    def at(q2_ours: float) -> None:
        q = to_opensim([0.0, q2_ours])
        hip_c.setValue(state, float(q[0]), False)
        knee_c.setValue(state, float(q[1]), False)
        model.realizePosition(state)

    children, joint_of = joint_tree(model)
    hip_j, knee_j = (joint_of[name] for name in COORDINATES)
    shank_root = child_body(knee_j)
    shank = descendants(children, [shank_root])
    thigh = [b for b in descendants(children, [child_body(hip_j)]) if b not in shank]
    bodyset = model.getBodySet()

    at(0.0)
    hip = _vec(hip_j.getChildFrame().getPositionInGround(state))
    knee = _vec(knee_j.getChildFrame().getPositionInGround(state))
    m1, com1, i1 = _segment([bodyset.get(b) for b in thigh], state)
    m2, com2, i2 = _segment([bodyset.get(b) for b in shank], state)
    joints = model.getJointSet()
    distal = [joints.get(i) for i in range(joints.getSize())
              if joints.get(i).getParentFrame().findBaseFrame().getName() == shank_root]
    ankle = _vec(distal[0].getChildFrame().getPositionInGround(state)) if distal else None

    l1s = []
    for q2 in np.linspace(0.0, 2.0, 21):
        at(float(q2))
        l1s.append(float(np.linalg.norm(
            _vec(knee_j.getChildFrame().getPositionInGround(state))[:2] - hip[:2])))
    at(0.0)

    planar = lambda a, b: float(np.linalg.norm((b - a)[:2]))  # noqa: E731
    g = -float(model.getGravity().get(1))
    params = LegParams(m1=m1, l1=planar(hip, knee), lc1=planar(hip, com1), I1=i1,
                       m2=m2, l2=planar(knee, ankle) if ankle is not None else planar(knee, com2),
                       lc2=planar(knee, com2), I2=i2, g=g)
    return Equivalent(params, tuple(thigh), tuple(shank), (min(l1s), max(l1s)),
                      _down_angle(hip, com1), _down_angle(hip, knee), _down_angle(knee, com2))


def model_errors(plant: OpenSimPlant, params: LegParams) -> tuple[float, float]:
    """Largest relative errors of a two-link model's M(q) and G(q) against the OpenSim plant's
    over :data:`GRID`: max ‖ΔM‖_F / ‖M‖_F and max |ΔG| / max |G|, one number each."""
    dyn = LegDynamics(params)
    dm, dg, gmax = 0.0, 0.0, 0.0
    for q in GRID:
        q = np.array(q)
        m_os, g_os = plant.generalized_terms(q)
        dm = max(dm, float(np.linalg.norm(dyn.mass_matrix(q) - m_os) / np.linalg.norm(m_os)))
        dg = max(dg, float(np.max(np.abs(dyn.gravity(q) - g_os))))
        gmax = max(gmax, float(np.max(np.abs(g_os))))
    return dm, dg / gmax


def report(eq: Equivalent, nominal: LegParams, errors_eq: tuple[float, float],
           errors_nom: tuple[float, float]) -> str:
    p = eq.params
    rows = [("m1 (thigh mass) [kg]", p.m1, nominal.m1), ("l1 (hip-knee) [m]", p.l1, nominal.l1),
            ("lc1 (hip-COM1) [m]", p.lc1, nominal.lc1), ("I1 (about COM1) [kg·m²]", p.I1, nominal.I1),
            ("m2 (shank+foot mass) [kg]", p.m2, nominal.m2), ("l2 (knee-ankle) [m]", p.l2, nominal.l2),
            ("lc2 (knee-COM2) [m]", p.lc2, nominal.lc2), ("I2 (about COM2) [kg·m²]", p.I2, nominal.I2),
            ("g [m/s²]", p.g, nominal.g)]
    out = ["| parameter | OpenSim leg (equivalent) | nominal (Winter) | nominal / OpenSim |",
           "|---|---|---|---|"]
    out += [f"| {name} | {a:.4f} | {b:.4f} | {b / a:.3f} |" for name, a, b in rows]
    deg = math.degrees
    out += ["",
            f"Thigh bodies: {', '.join(eq.bodies_thigh)}; shank+foot bodies: "
            f"{', '.join(eq.bodies_shank)} (ankle welded at 0).",
            f"l1 varies {eq.l1_range[0]:.4f}-{eq.l1_range[1]:.4f} m over knee flexion 0-2 rad "
            "(moving knee centre).",
            "Off-axis geometry at q = 0 (+ = forward of straight down): thigh COM "
            f"{deg(eq.thigh_com_angle):+.2f}°, knee centre {deg(eq.knee_centre_angle):+.2f}°, "
            f"shank+foot COM {deg(eq.shank_com_angle):+.2f}° (the forward foot).",
            "",
            f"Two-link model vs OpenSim's own M(q), G(q) over {len(GRID)} poses "
            "(hip -0.4…1.0 rad, knee 0…1.4 rad): largest ‖ΔM‖/‖M‖, largest |ΔG| / max |G|",
            "",
            "| two-link parameters | M error | G error |", "|---|---|---|",
            f"| OpenSim equivalent (above) | {errors_eq[0]:.1%} | {errors_eq[1]:.1%} |",
            f"| nominal (the controller's) | {errors_nom[0]:.1%} | {errors_nom[1]:.1%} |"]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m exo_plant_sim.opensim_equivalent",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--model-file", default=str(DEFAULT_MODEL), help="the .osim file")
    ap.add_argument("--height", type=float, default=1.814, help="nominal model: height [m]")
    ap.add_argument("--mass", type=float, default=72.6, help="nominal model: body mass [kg]")
    args = ap.parse_args(argv)
    plant = OpenSimPlant(OpenSimPlantConfig(model_file=args.model_file, muscles="remove",
                                            disturbance=DisturbanceConfig("none")))
    eq = equivalent(plant)
    nominal = LegParams.anthropometric(args.height, args.mass)
    print(report(eq, nominal, model_errors(plant, eq.params), model_errors(plant, nominal)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
