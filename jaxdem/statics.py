r"""Linear static equilibrium of a bonded scene, matrix-free, with implicit gradients.

The third way to run a scene, beside the `Simulation` driver and the differentiable
`rollout` (jaxdem/simulate.py): no time stepping, the static solution of the problem
linearised about the reference configuration (the System as make_system built it: bonds at
rest, zero stored force). It lives at the package top level, beside simulate.py, because it
is a driver of the whole System (bodies, fixed dofs, bond lists, traced bond parameters),
not a piece of the time step in jaxdem/dynamics/.

Unknowns: the generalised displacement q (N, 6) of every body, translation u (m) and
rotation theta (rad) about x, y, z; beams and parallel bonds carry moments, so rotations are
dofs. A dof with bodies.fixed set takes a prescribed value; the others (free) are solved for.

The bond law is the project's own incremental kernel, not a re-derivation
(`jaxdem.dynamics.forces._bond_contacts`, i.e. contacts.bonds.bond_update and the same
stiffnesses and scatter the time step uses). One increment of that kernel from the reference
state, with the bodies at their reference positions, velocities v = u, spins w = theta and
dt = 1, is the bond response to the small total displacement q: the increment at the
contact point is du = u2 + theta2 x a2 - u1 - theta1 x a1 and dtheta = theta2 - theta1 in
the reference frame (n, t1, t2), and the stored force starts from zero. Its only non-linear
part is the carry of the frame t1 by the mean spin about n (which turns the beam's two shear
and bending axes, O(q^2) in the force), so the residual is linearised at q = 0 (jax.linearize):
the bond forces are F(q) = -K q with K = B^T D B, B the contact kinematics and D the
diagonal bond stiffnesses, symmetric positive semi-definite, and positive definite on the
free dofs once the structure is held. This is the small-strain (geometrically linear) limit of
the dynamic tests; their geometric non-linearity (large rotations, stress stiffening) is
not in it.

Equilibrium F(q) + f = 0 on the free dofs, f the applied forces and moments:

    K_ff q_f = f_f - K_fc q_c

solved for the compressed vector of free dofs only (a masked full-size operator makes the
adjoint solve fail to converge: a prototype's finding) with preconditioned conjugate
gradients, `jax.scipy.sparse.linalg.cg`, K v = -J v from the linearised kernel. Jacobi
preconditioner: the per-body translational / rotational stiffness sums the kernel already
reports (ContactSums.stiffness), under stop_gradient: it changes the iterations, not the
solution. cg is a `lax.custom_linear_solve` (symmetric), so its derivative with respect to
every traced input (bond parameters in the operator, loads, prescribed displacements) is the
implicit one: one more CG solve with the same operator (the adjoint), never an unrolled
iteration.

Tolerance: cg stops at |r| <= tol |b| (relative, default 1e-12; the adjoint solve uses the
same). jax's cg reports neither iterations nor success, so the solution is checked here:
the true relative residual |K_ff q_f - b| / |b| is returned with `converged = residual <=
check_factor * tol` (the recursive CG residual may drift a little from the true one), and
the host wrapper `solve_checked` raises StaticConvergenceError when it fails.
`cg_iterations` counts the iterations of the same preconditioned CG (a diagnostic, not
differentiated).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import validation as V
from jaxdem.dynamics.forces import _bond_contacts
from jaxdem.tree import pytree

DEFAULT_TOL = 1e-12
CHECK_FACTOR = 100.0


class StaticConvergenceError(RuntimeError):
    """The static CG solve did not reach its tolerance within maxiter."""


@pytree
class StaticSolution:
    """q (N,6) generalised displacement (u in m, theta in rad), the prescribed values on fixed
    dofs; force (N,6) generalised bond force on each body at q (force, moment; -K q), so the
    reaction that holds a fixed dof is -force - applied; residual: |K_ff q_f - b| / |b|
    (b = 0: absolute); converged: residual <= check_factor tol."""
    q: jax.Array
    force: jax.Array
    residual: jax.Array
    converged: jax.Array


def free_dofs(system) -> np.ndarray:
    """Flat indices (into q.reshape(-1), 6 per body) of the free dofs (host side, static)."""
    return np.flatnonzero(~np.asarray(system.bodies.fixed).reshape(-1))


def check_scene(scene, system):
    """The linear static problem covers bonded interactions only: unbonded contacts and walls
    are non-smooth (they open and slide) and have no linearisation about a rest state."""
    if scene.interactions:
        raise V.ConfigError("statics: the scene has unbonded contact interactions "
                            f"{[i.name for i in scene.interactions]}; only bonds are linearised")
    if system.walls.n_planes or system.walls.n_cylinders:
        raise V.ConfigError("statics: the system has walls; only bonds are linearised")
    if not scene.bonds:
        raise V.ConfigError("statics: the scene has no bond interaction")


def _at_rest(blist):
    """The bond list in its reference state: no stored force or moment (frame kept)."""
    s = blist.state
    z = jnp.zeros_like
    return blist.replace(state=s.replace(fn=z(s.fn), fs=z(s.fs), mt=z(s.mt), mb=z(s.mb)))


def bond_response(scene, system, q):
    """Generalised bond force (N,6) and per-body stiffness sums (N,2) for the small total
    displacement q (N,6) from the reference: one increment of the bond kernel with v = u,
    w = theta, dt = 1 from the rest state (module docstring). Linear in q to first order."""
    b = system.bodies
    dtype = b.position.dtype
    body = b.replace(velocity=q[:, :3], omega=q[:, 3:])
    force = jnp.zeros((b.n, 6), dtype)
    stiff = jnp.zeros((b.n, 2), dtype)
    one = jnp.ones((), dtype)
    for inter, params, blist in zip(scene.bonds, system.bond_params, system.bonds):
        s, _ = _bond_contacts(inter, params, _at_rest(blist), body, one)
        force = force + jnp.concatenate([s.force, s.moment], -1)
        stiff = stiff + s.stiffness
    return force, stiff


def linear_operator(scene, system):
    """(J, diag): J(v) = dF/dq v (N,6) -> (N,6), the linearised bond force (J = -K), and a
    per-dof stiffness scale (N,6) for the Jacobi preconditioner."""
    q0 = jnp.zeros((system.bodies.n, 6), system.bodies.position.dtype)
    (_, stiff), lin = jax.linearize(lambda q: bond_response(scene, system, q), q0)
    diag = jnp.concatenate([jnp.repeat(stiff[:, :1], 3, 1), jnp.repeat(stiff[:, 1:], 3, 1)], 1)
    return (lambda v: lin(v)[0]), diag


def _problem(scene, system, free, prescribed, load):
    """(matvec qf -> K_ff qf, rhs b = f_f - K_fc q_c, Jacobi diagonal, q_c (6N,), jac, f)."""
    b = system.bodies
    n, dtype = b.n, b.position.dtype
    if prescribed is None:
        prescribed = jnp.zeros((n, 6), dtype)
    if load is None:
        load = jnp.concatenate([b.applied_force, b.applied_moment], -1)
    fixed = jnp.asarray(np.setdiff1d(np.arange(6 * n), free))
    q_c = jnp.zeros(6 * n, dtype).at[fixed].set(jnp.reshape(prescribed, -1)[fixed])
    jac, diag = linear_operator(scene, system)

    def matvec(qf):                                     # K_ff qf = -(J full(qf))_f
        full = jnp.zeros(6 * n, dtype).at[free].set(qf)
        return -jnp.reshape(jac(jnp.reshape(full, (n, 6))), -1)[free]

    rhs = (jnp.reshape(load, -1) + jnp.reshape(jac(jnp.reshape(q_c, (n, 6))), -1))[free]
    d = jax.lax.stop_gradient(jnp.reshape(diag, -1)[free])
    return matvec, rhs, jnp.where(d > 0, d, 1.0), q_c, jac, load


def solve_linear_static(scene, system, free, prescribed=None, load=None, tol=DEFAULT_TOL,
                        maxiter=None, check_factor=CHECK_FACTOR, x0=None):
    """Static equilibrium of the linearised bonded problem (pure, jit- and grad-able with
    scene and free closed over).

    free: free_dofs(system) (numpy, static). prescribed (N,6): the displacement of the fixed
    dofs (its free entries are ignored); None: zero. load (N,6): applied force and moment
    (None: bodies.applied_force / applied_moment). maxiter None: jax's default, 10 x the
    number of free dofs. Returns a StaticSolution."""
    n = system.bodies.n
    free = np.asarray(free)
    matvec, rhs, d, q_c, jac, load = _problem(scene, system, free, prescribed, load)
    qf, _ = jax.scipy.sparse.linalg.cg(matvec, rhs, x0=x0, tol=tol, atol=0.0,
                                       maxiter=maxiter, M=lambda r: r / d)
    q = jnp.reshape(q_c.at[free].set(qf), (n, 6))
    force = jac(q)
    # the true residual K_ff q_f - b = -(J q + f)_f, from the force (no extra operator copy)
    rnorm = jnp.linalg.norm(jnp.reshape(force + load, -1)[free])
    bnorm = jnp.linalg.norm(rhs)
    residual = jax.lax.stop_gradient(
        jnp.where(bnorm > 0, rnorm / jnp.where(bnorm > 0, bnorm, 1.0), rnorm))
    return StaticSolution(q, force, residual, residual <= check_factor * tol)


def solve_checked(scene, system, prescribed=None, load=None, tol=DEFAULT_TOL, maxiter=None):
    """Host-side: check the scene, solve (jitted) and raise StaticConvergenceError when the
    CG residual misses its tolerance."""
    check_scene(scene, system)
    free = free_dofs(system)
    sol = jax.jit(lambda s, p, f: solve_linear_static(scene, s, free, p, f, tol, maxiter))(
        system, prescribed, load)
    if not bool(sol.converged):
        raise StaticConvergenceError(f"static CG solve: relative residual {float(sol.residual):.3g}"
                                     f" > {CHECK_FACTOR:g} x tol {tol:g} (maxiter {maxiter})")
    return sol


def cg_iterations(scene, system, free, prescribed=None, load=None, tol=DEFAULT_TOL,
                  maxiter=None):
    """Iterations the preconditioned CG of solve_linear_static takes to |r| <= tol |b| (the
    same operator, preconditioner and stopping rule; a diagnostic, jax's cg does not report
    it). Returns (iterations, recursive relative residual)."""
    free = np.asarray(free)
    matvec, rhs, d, _, _, _ = _problem(scene, system, free, prescribed, load)
    maxiter = 10 * len(free) if maxiter is None else maxiter
    bnorm = jnp.linalg.norm(rhs)

    def cond(c):
        k, _, r, _, _ = c
        return (jnp.linalg.norm(r) > tol * bnorm) & (k < maxiter)

    def body(c):
        k, x, r, p, rz = c
        ap = matvec(p)
        alpha = rz / jnp.vdot(p, ap)
        x, r = x + alpha * p, r - alpha * ap
        z = r / d
        rz_new = jnp.vdot(r, z)
        return k + 1, x, r, z + (rz_new / rz) * p, rz_new

    z0 = rhs / d
    k, _, r, _, _ = jax.lax.while_loop(cond, body, (0, jnp.zeros_like(rhs), rhs, z0,
                                                    jnp.vdot(rhs, z0)))
    return k, jnp.linalg.norm(r) / bnorm
