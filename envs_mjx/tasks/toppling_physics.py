"""Mechanics of the toppling task's L-shaped object: when a horizontal push tips it instead of
sliding it, and the MuJoCo model fields that describe one object (pure JAX, jit/vmap-able).

The L is the union of two boxes of depth B (along y), standing on the table:
  foot:    full size (W + L, B, T): the base plate, on the table, from the back face (x = 0)
           to the pivot edge (x = W + L);
  upright: full size (W, B, H - T), on top of the foot at the back (x in [0, W], z in [T, H]).
So the object is an upright of thickness W and height H with a foot of length L sticking out
forward, and only the foot touches the table while the object stands (4 box-plane contacts,
not 8: cheaper, and with a 4-iteration Newton solver 8 made the first push blow up).  A finger pushes the
back face (x = 0) towards +x at height h above the table: the foot points away from the finger.

Quasi-static threshold.  With M = m_u + m_f, r = m_f / M and mu the object-table friction, the
pivot is the foot's front bottom edge and the centre of mass lies a horizontal distance
    d = W + L - (m_u W/2 + m_f (W + L)/2) / M = W/2 + (1 - r/2) L
behind it.  A frictionless finger pushes horizontally with force F.  The object starts to slide
when F = mu M g (the table friction acts in the table plane: no moment about the pivot), and to
tip when the push's moment about the pivot beats gravity's, F h > M g d.  Whichever F reaches
first wins:
    h* = d / mu        below it the object slides (F never exceeds mu M g while sliding),
                       above it it tips at F = M g d / h < mu M g.
M cancels: only the mass distribution r and the foot length L matter (two boxes of one density
would make h* a function of L alone).  A finger friction mu_f drags the back face down as it
rises while tipping and raises h* by at most mu_f (W + L); the task's finger-object contact
therefore has friction 0.01 (< 0.9 mm).  Soft contacts (the object leans a little before the
back edge lifts) and dynamics (accelerating the object, contact chatter) make the simulated
object tip slightly earlier: pushed by the robot finger at 4 cm/s it starts tipping 1.4-3.6 mm
below h* (40 objects; 1.5-2.4 mm at 2 cm/s, 1-8 mm at 8 cm/s); tests/test_task_toppling.py
checks that it slides 1 cm below h* and topples 1 cm above.

Per-episode object.  The task draws the foot length L, the foot's mass share r and the total
mass M independently (each uniform in a config range) and derives h* from them (toppling.py);
M cancels in h*, and varying it varies the sliding force mu M g, so a filter cannot read h* off
the sliding force alone.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import mujoco
import numpy as np


class LShape(NamedTuple):
    """One L-shaped object (f32[...] each; m, kg, kg)."""

    foot_length_m: jnp.ndarray
    upright_mass_kg: jnp.ndarray
    foot_mass_kg: jnp.ndarray


# -- the analytic threshold ----------------------------------------------------------------------
def com_to_pivot_m(foot_length_m, upright_mass_kg, foot_mass_kg, upright_thickness_m):
    """Horizontal distance d (m) from the centre of mass to the foot's front bottom edge.

    foot_length_m: L, how far the foot sticks out in front of the upright (m)."""
    total_kg = upright_mass_kg + foot_mass_kg
    plate_m = upright_thickness_m + foot_length_m  # the foot plate runs from the back face to the pivot
    com_x_m = (upright_mass_kg * upright_thickness_m / 2 + foot_mass_kg * plate_m / 2) / total_kg
    return plate_m - com_x_m


def toppling_height_m(foot_length_m, upright_mass_kg, foot_mass_kg, upright_thickness_m, table_friction):
    """h* = d / mu (m): the push height above which the object tips instead of sliding."""
    return com_to_pivot_m(foot_length_m, upright_mass_kg, foot_mass_kg, upright_thickness_m) / table_friction


def foot_length_for_threshold_m(toppling_height_m_, foot_mass_fraction, upright_thickness_m, table_friction):
    """Inverse of `toppling_height_m` for the foot length (m), given r = m_f / M."""
    lever_m = table_friction * toppling_height_m_
    return (lever_m - upright_thickness_m / 2) / (1 - foot_mass_fraction / 2)


# -- rigid-body quantities -----------------------------------------------------------------------
def box_inertia_kgm2(mass_kg, full_size_m):
    """f32[3]: principal moments (kg m^2) of a solid box of full edge lengths `full_size_m` f32[3]."""
    sq = jnp.square(jnp.asarray(full_size_m))
    return mass_kg / 12.0 * jnp.stack([sq[1] + sq[2], sq[0] + sq[2], sq[0] + sq[1]])


def _skew(r):
    """f32[3,3] with _skew(r) @ w = r x w."""
    zero = jnp.zeros_like(r[0])
    return jnp.stack([jnp.stack([zero, -r[2], r[1]]),
                      jnp.stack([r[2], zero, -r[0]]),
                      jnp.stack([-r[1], r[0], zero])])


def free_body_mass_matrix(masses_kg, coms_m, inertias_kgm2, armature):
    """f32[6,6]: joint-space inertia of a free joint carrying rigid bodies, at identity orientation.

    masses_kg: f32[n]; coms_m: f32[n,3] body centres of mass relative to the joint anchor (m);
    inertias_kgm2: f32[n,3] principal moments about each centre of mass, axes = world axes;
    armature: f32[6].  MuJoCo's free-joint velocity is (v of the anchor in world, w in the body
    frame); each body's COM moves at v - [r]x w.
    """
    def one(mass, r, inertia):
        s = _skew(r)
        eye = jnp.eye(3, dtype=s.dtype)
        top = jnp.concatenate([mass * eye, -mass * s], axis=1)
        bottom = jnp.concatenate([mass * s, jnp.diag(inertia) + mass * s.T @ s], axis=1)
        return jnp.concatenate([top, bottom], axis=0)

    blocks = [one(masses_kg[i], coms_m[i], inertias_kgm2[i]) for i in range(masses_kg.shape[0])]
    return sum(blocks) + jnp.diag(armature)


def free_body_invweights(mass_matrix, coms_m):
    """MuJoCo's mj_setConst quantities for a free-joint subtree at qpos0.

    Returns (body_invweight0 f32[n,2], dof_invweight0 f32[6], dof_M0 f32[6]):
    body: mean diagonal of J M^-1 J^T over the translational and rotational rows of each body's
    COM Jacobian; dof: mean diagonal of M^-1 over the 3 translational / 3 rotational dofs.
    """
    m_inv = jnp.linalg.inv(mass_matrix)
    eye = jnp.eye(3, dtype=mass_matrix.dtype)

    def body(r):
        jac = jnp.concatenate([jnp.concatenate([eye, -_skew(r)], axis=1),
                               jnp.concatenate([jnp.zeros_like(eye), eye], axis=1)], axis=0)
        a = jac @ m_inv @ jac.T
        return jnp.stack([jnp.trace(a[:3, :3]) / 3, jnp.trace(a[3:, 3:]) / 3])

    body_iw = jnp.stack([body(coms_m[i]) for i in range(coms_m.shape[0])])
    diag = jnp.diag(m_inv)
    dof_iw = jnp.concatenate([jnp.full((3,), diag[:3].mean()), jnp.full((3,), diag[3:].mean())])
    return body_iw, dof_iw, jnp.diag(mass_matrix)


# -- the model fields of one object --------------------------------------------------------------
class LObjectIds(NamedTuple):
    """Static (host int) addresses of the L-object in a compiled MjModel."""

    upright_body: int
    foot_body: int
    foot_geom: int
    dof_adr: int  # first of the free joint's 6 dofs
    ancestors: tuple[int, ...]  # bodies above the upright (their subtree mass includes it)


def lobject_ids(model: mujoco.MjModel, upright_body: str, foot_body: str, foot_geom: str) -> LObjectIds:
    """Look up the object and check the layout the field formulas assume (host side, once)."""
    ub = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, upright_body)
    fb = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, foot_body)
    fg = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, foot_geom)
    if min(ub, fb, fg) < 0:
        raise ValueError(f"model lacks body {upright_body!r}, body {foot_body!r} or geom {foot_geom!r}")
    if model.body_parentid[fb] != ub or model.body_jntnum[fb] != 0 or model.body_jntnum[ub] != 1:
        raise ValueError("the foot must be a joint-less child of the upright, which has one free joint")
    jnt = model.body_jntadr[ub]
    if model.jnt_type[jnt] != mujoco.mjtJoint.mjJNT_FREE:
        raise ValueError("the upright's joint must be a free joint")
    for b in (ub, fb):  # formulas assume COM at the body origin and principal axes = body axes
        if np.any(model.body_ipos[b] != 0) or np.any(model.body_iquat[b] != (1, 0, 0, 0)) \
                or np.any(model.body_quat[b] != (1, 0, 0, 0)):
            raise ValueError(f"body {model.body(b).name!r} must have identity quat and COM at its origin")
    ancestors, p = [], int(model.body_parentid[ub])
    while True:
        ancestors.append(p)
        if p == 0:
            break
        p = int(model.body_parentid[p])
    return LObjectIds(int(ub), int(fb), int(fg), int(model.jnt_dofadr[jnt]), tuple(ancestors))


def lobject_model_fields(model: mujoco.MjModel, ids: LObjectIds, shape: LShape, *,
                         upright_size_m, foot_thickness_m) -> dict[str, jnp.ndarray]:
    """Full model-field arrays (float32) for one object: the primary fields and every constant
    MuJoCo derives from them that the physics reads.

    Layout (see the module docstring): the upright body (free joint) carries the upright box
    (W, B, H - T) at its origin; its joint-less child body carries the foot plate (W + L, B, T)
    at its origin, placed at (L/2, 0, -H/2) from the upright's centre.
    Changed: geom_size, geom_rbound, geom_aabb (foot box), body_pos (foot), body_mass,
    body_inertia, body_subtreemass, body_invweight0, dof_invweight0, dof_M0.  Not changed here
    (not in mjx.Model, unused with the task's explicit <pair> contacts): bvh_aabb; nor
    stat.meaninertia (a nested statistic; it only scales the solver's stopping tolerance).
    upright_size_m: (W, B, H) full sizes (m) of the whole object's upright part (H = total height).
    """
    f32 = jnp.float32
    w, b, h = (float(x) for x in upright_size_m)
    t = float(foot_thickness_m)
    foot_len = jnp.asarray(shape.foot_length_m, f32)
    m_u = jnp.asarray(shape.upright_mass_kg, f32)
    m_f = jnp.asarray(shape.foot_mass_kg, f32)
    ub, fb, fg, dof = ids.upright_body, ids.foot_body, ids.foot_geom, ids.dof_adr

    foot_half = jnp.stack([(w + foot_len) / 2, jnp.asarray(b / 2, f32), jnp.asarray(t / 2, f32)])
    foot_pos = jnp.stack([foot_len / 2, jnp.zeros((), f32), jnp.asarray(-h / 2, f32)])
    inertia_u = box_inertia_kgm2(m_u, jnp.asarray([w, b, h - t], f32))
    inertia_f = box_inertia_kgm2(m_f, 2 * foot_half)

    masses = jnp.stack([m_u, m_f])
    coms = jnp.stack([jnp.zeros(3, f32), foot_pos])
    armature = jnp.asarray(model.dof_armature[dof:dof + 6], f32)
    mass_matrix = free_body_mass_matrix(masses, coms, jnp.stack([inertia_u, inertia_f]), armature)
    body_iw, dof_iw, dof_m0 = free_body_invweights(mass_matrix, coms)

    old_total = float(model.body_subtreemass[ub])
    subtree = jnp.asarray(model.body_subtreemass, f32)
    subtree = subtree.at[jnp.asarray(ids.ancestors)].add(m_u + m_f - old_total)
    subtree = subtree.at[ub].set(m_u + m_f).at[fb].set(m_f)

    return {
        "geom_size": jnp.asarray(model.geom_size, f32).at[fg].set(foot_half),
        "geom_rbound": jnp.asarray(model.geom_rbound, f32).at[fg].set(jnp.linalg.norm(foot_half)),
        "geom_aabb": jnp.asarray(model.geom_aabb, f32).at[fg].set(
            jnp.concatenate([jnp.zeros(3, f32), foot_half])),
        "body_pos": jnp.asarray(model.body_pos, f32).at[fb].set(foot_pos),
        "body_mass": jnp.asarray(model.body_mass, f32).at[ub].set(m_u).at[fb].set(m_f),
        "body_inertia": jnp.asarray(model.body_inertia, f32).at[ub].set(inertia_u).at[fb].set(inertia_f),
        "body_subtreemass": subtree,
        "body_invweight0": jnp.asarray(model.body_invweight0, f32).at[ub].set(body_iw[0]).at[fb].set(body_iw[1]),
        "dof_invweight0": jnp.asarray(model.dof_invweight0, f32).at[dof:dof + 6].set(dof_iw),
        "dof_M0": jnp.asarray(model.dof_M0, f32).at[dof:dof + 6].set(dof_m0),
    }
