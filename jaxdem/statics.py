r"""Static equilibrium of a bonded scene, linear and geometrically non-linear, matrix-free,
with implicit gradients.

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

Geometrically non-linear statics (solve_nonlinear_static)
----------------------------------------------------------
The same unknowns and the same kernel, without the linearisation: equilibrium
R_f(q) = (F(q) + f)_f = 0 under the full kinematics of the incremental bond law (updated
positions and contact normals, contact-point arms, the frame and stored shear / bending
carried with the rotating contact plane). The kernel is incremental (hypoelastic): its force
depends on the path, not only on q. F(q) is made a function of q alone by fixing the path
(internal_force): the straight path s q, s from 0 to 1, in `substeps` equal sub-increments
from the rest state; sub-increment k runs the kernel once with the bodies at the midpoint
x0 + (k + 1/2) u / S, velocities u / S, spins theta / S, dt = 1 (theta: the integral of the
spin, as in the time step, where orientations do not enter the bond law); then one
evaluation with a zero increment at the end configuration x0 + u projects the stored vectors
onto the final contact planes and gives the force and moment with the final arms. This is
what the dynamic driver integrates with thousands of small end-point increments; the
midpoint rule makes the sub-increment error O(1/S^2) on the geometric terms (ASM of
ss20_beam at 40 N: k_t = 0.21933, 0.21918, 0.21914 N m/deg at S = 1, 2, 4, so S = 2 is
0.02 % from the S -> infinity limit; the default is 2; a chain bent to 29 degrees is
within 1.1e-3 of the exact polygon at S = 2 and 2.7e-4 at S = 4,
tests/test_statics_nonlinear.py). The dynamic tests reach their end state by another path
(the ASM: a damped transient from the full dead load at t = 0; SRT, MAT: a slow clamp
motion); the path enters only through the hypoelastic carry of the stored shear and bending
(normal forces are path-independent to the sub-increment error), and the measured ASM
differences are 0.01 % (benchmarks/results/statics.md). F is differentiable in q, and equal
to the linear solver's -K q to first order (at q = 0 the midpoint geometry is the
reference one).

One point needs care: the carry of a stored vector onto a new plane keeps its magnitude
(|v| P v / |P v|), whose jax derivative at v = 0 is zero instead of the in-plane projection,
so a bond whose stored shear or bending moment is exactly zero (the rest state; symmetric
pulls such as the SRT) would lose its stiffness from the tangent. Before each kernel call the
stored shear force and bending moment get SEED (1e-100) times the bond frame t1 (in the
plane): below the last bit of any stored value above 1e-84, so no value changes, and
the carry of a zero vector then has the in-plane projection as its derivative.

Newton-Krylov: the tangent J = dR/dq_f is jax.linearize of internal_force (the kernel's own
forward-mode derivative), matrix-free. It is not symmetric (the kernel is hypoelastic: a
relative asymmetry ~5e-4 measured on the ASM at 40 N), so the Newton steps use
Jacobi-preconditioned BiCGSTAB (bicgstab here: a while_loop with one operator product per
pass, which keeps the compiled loop small), with the inexact-Newton forcing
min(1e-2, |R| / |b|). The first Newton step from q = 0 solves the linear problem (the
tangent there is -K). load_steps > 1 applies the load (and the prescribed displacement) in
equal steps, each solved from the last equilibrium; one step suffices for the grid tests
(Newton iterations per case in benchmarks/results/statics.md).

Derivatives: the solve is a lax.custom_root of R(q_f; p) with p every traced input (bond
parameters, loads, prescribed displacements). Its derivative is the implicit one,
dq/dp = -J^-1 dR/dp at the converged equilibrium: one BiCGSTAB solve with J (forward mode)
or J^T (reverse mode, through lax.custom_linear_solve's transpose) to adjoint_tol, never a
derivative of the Newton iterations. Convergence: residual = |R_f(q)| / |b| (b the linear
problem's right-hand side f_f - K_fc q_c), converged when every load step's Newton loop
reached tol and the final residual is below CHECK_FACTOR tol; solve_nonlinear_checked raises
StaticConvergenceError otherwise.

The module passes 400 lines because about 110 of them are this derivation, which the code
follows line by line; the linear and the non-linear solver share the bond response, the
free-dof problem and the checks, so they stay together.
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
    for inter in scene.bonds:
        s, _ = _bond_contacts(inter, system.bond_params[inter.name],
                              _at_rest(system.bonds[inter.name]), body, one)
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


# -- geometrically non-linear statics ------------------------------------------------------

DEFAULT_NL_TOL = 1e-10
DEFAULT_SUBSTEPS = 2
# a seed stored shear force / bending moment (N, N m) along the bond frame: below the last
# bit of any stored value that is not exactly zero, so it changes no value; it gives the
# magnitude-preserving carry of a zero stored vector its in-plane derivative (module docstring)
SEED = 1e-100


def _seeded(blist):
    """The bond list with SEED t1 added to the stored shear force and bending moment."""
    s = blist.state
    e = SEED * s.frame
    return blist.replace(state=s.replace(fs=s.fs + e, mb=s.mb + e))


def internal_force(scene, system, q, substeps=DEFAULT_SUBSTEPS):
    """Generalised bond force (N,6) at the total displacement q (N,6) from the reference:
    the incremental kernel stepped from rest along the straight path s q, s in [0, 1], in
    `substeps` equal sub-increments with the geometry at each sub-increment's midpoint, then
    evaluated once with a zero increment at the end configuration x0 + u (module docstring).
    Equal to F(q) of the linear solver to first order in q."""
    b = system.bodies
    dtype = b.position.dtype
    x0 = b.position
    one = jnp.ones((), dtype)
    u, th = q[:, :3], q[:, 3:]
    pairs = tuple((inter, system.bond_params[inter.name]) for inter in scene.bonds)
    blists0 = tuple(_at_rest(system.bonds[inter.name]) for inter in scene.bonds)

    def step(blists, k):
        s = (k + 0.5) / substeps
        body = b.replace(position=x0 + s * u, velocity=u / substeps, omega=th / substeps)
        return tuple(_bond_contacts(inter, params, _seeded(bl), body, one)[1]
                     for (inter, params), bl in zip(pairs, blists)), None

    blists, _ = jax.lax.scan(step, blists0, jnp.arange(substeps, dtype=dtype))
    body = b.replace(position=x0 + u, velocity=jnp.zeros_like(u), omega=jnp.zeros_like(th))
    force = jnp.zeros((b.n, 6), dtype)
    for (inter, params), bl in zip(pairs, blists):
        s, _ = _bond_contacts(inter, params, _seeded(bl), body, one)
        force = force + jnp.concatenate([s.force, s.moment], -1)
    return force


@pytree
class NonlinearStaticSolution:
    """q (N,6) generalised displacement (u in m; theta, the integral of the spin along the
    path, rad), the prescribed values on fixed dofs; force (N,6) generalised bond force on
    each body at q (internal_force); residual: |R_f(q)| / |b| at the full load (R = force +
    load on the free dofs, b = f_f - K_fc q_c the linear problem's right-hand side);
    converged: every load step's Newton loop ended at |R| <= tol |b| and the final residual
    is below CHECK_FACTOR tol; iterations: Newton iterations over all load
    steps; krylov_iterations: BiCGSTAB iterations over all Newton steps."""
    q: jax.Array
    force: jax.Array
    residual: jax.Array
    converged: jax.Array
    iterations: jax.Array
    krylov_iterations: jax.Array


def bicgstab(matvec, b, d, tol, maxiter, x0=None):
    """Preconditioned BiCGSTAB (right preconditioner x -> x / d) for A x = b, stopping at
    |b - A x| <= tol |b| (the recursive residual) or maxiter iterations. Returns (x,
    iterations, relative residual). Each pass of the while_loop is one half-iteration with
    one product A v (the two halves selected by parity), so the operator appears once in the
    compiled loop. Not differentiable (the implicit solves wrap it in custom_linear_solve)."""
    x = jnp.zeros_like(b) if x0 is None else x0
    r = b if x0 is None else b - matvec(x)
    bnorm = jnp.linalg.norm(b)
    bnorm = jnp.where(bnorm > 0, bnorm, 1.0)
    rhat = r
    one = jnp.ones((), b.dtype)
    z = jnp.zeros_like(b)

    def cond(c):
        h, _, r, *_ = c
        return (jnp.linalg.norm(r) > tol * bnorm) & (h < 2 * maxiter)

    def body(c):
        h, x, r, p, v, s, rho, alpha, omega = c
        first = h % 2 == 0
        # first half: new search direction p, product v = A p / d
        rho_new = jnp.vdot(rhat, r)
        beta = (rho_new / rho) * (alpha / omega)
        p_new = r + beta * (p - omega * v)
        w = matvec(jnp.where(first, p_new, s) / d)
        # first half: alpha, s = r - alpha v; second half: omega, x and r
        alpha_new = rho_new / jnp.vdot(rhat, w)
        s_new = r - alpha_new * w
        tt = jnp.vdot(w, w)
        om = jnp.where(tt > 0, jnp.vdot(w, s) / jnp.where(tt > 0, tt, 1.0), 0.0)
        x2 = x + alpha * p / d + om * s / d
        r2 = s - om * w
        # a first half leaves r at s_new so the stopping test sees the half-step residual
        return (h + 1,
                jnp.where(first, x, x2),
                jnp.where(first, s_new, r2),
                jnp.where(first, p_new, p),
                jnp.where(first, w, v),
                jnp.where(first, s_new, s),
                jnp.where(first, rho_new, rho),
                jnp.where(first, alpha_new, alpha),
                jnp.where(first, omega, om))

    h, x, r, p, v, s, rho, alpha, omega = jax.lax.while_loop(
        cond, body, (0, x, r, z, z, z, one, one, one))
    # stopped after a first half (|s| small): x takes the alpha step
    x = jnp.where(h % 2 == 1, x + alpha * p / d, x)
    return x, (h + 1) // 2, jnp.linalg.norm(r) / bnorm


def solve_nonlinear_static(scene, system, free, prescribed=None, load=None, tol=DEFAULT_NL_TOL,
                           load_steps=1, substeps=DEFAULT_SUBSTEPS, max_newton=25,
                           maxiter=None, adjoint_tol=None):
    """Static equilibrium of the bonded scene under the kinematics of the incremental bond
    kernel: R_f(q_f) = (internal_force(q) + load)_f = 0 by Newton-Krylov with load stepping
    (pure, jit- and grad-able with scene and free closed over).

    free, prescribed, load: as solve_linear_static. load_steps: the load and the prescribed
    displacement applied in that many equal steps, each solved by Newton from the previous
    equilibrium. Newton: the tangent J = dR/dq_f (jax.linearize of internal_force) solved by
    Jacobi-preconditioned BiCGSTAB to the relative tolerance min(1e-2, max(|R| / |b|,
    0.1 tol |b| / |R|)) (inexact Newton: superlinear, and no tighter than the last step to
    tol / 10 needs), at most maxiter iterations (None: the number of free dofs), until
    |R| <= tol |b| (b: the linear right-hand side) or max_newton iterations per load step.
    tol and max_newton may be traced. The solution is a
    lax.custom_root of R: its derivative with respect to every traced input (bond parameters,
    loads, prescribed displacements) is -J^-1 dR/dp at the equilibrium, one BiCGSTAB solve
    with J (forward mode) or J^T (reverse mode) to adjoint_tol (default tol / 100), never the
    Newton iterations. Returns a NonlinearStaticSolution."""
    b = system.bodies
    n, dtype = b.n, b.position.dtype
    free = np.asarray(free)
    if prescribed is None:
        prescribed = jnp.zeros((n, 6), dtype)
    if load is None:
        load = jnp.concatenate([b.applied_force, b.applied_moment], -1)
    adjoint_tol = tol / 100 if adjoint_tol is None else adjoint_tol
    maxiter = len(free) if maxiter is None else maxiter
    fixed = jnp.asarray(np.setdiff1d(np.arange(6 * n), free))
    q_c = jnp.zeros(6 * n, dtype).at[fixed].set(jnp.reshape(prescribed, -1)[fixed])
    lf = jnp.reshape(load, -1)[free]
    jac, diag = linear_operator(scene, system)
    d = jax.lax.stop_gradient(jnp.reshape(diag, -1)[free])
    d = -jnp.where(d > 0, d, 1.0)                   # J ~ -K: the preconditioner's sign
    # the reference |R_start|: the linear problem's right-hand side |f_f - K_fc q_c|
    scale = jnp.linalg.norm(jnp.reshape(jac(jnp.reshape(q_c, (n, 6))), -1)[free] + lf)
    scale = jax.lax.stop_gradient(jnp.where(scale > 0, scale, 1.0))

    def res(qf, lam, sysm, qc, lf):
        q = jnp.reshape((lam * qc).at[free].set(qf), (n, 6))
        return jnp.reshape(internal_force(scene, sysm, q, substeps), -1)[free] + lam * lf

    # the solve itself sees the inputs as constants (custom_root differentiates f only)
    const = jax.lax.stop_gradient((system, q_c, lf))
    one = jnp.ones((), dtype)
    qf0 = jnp.zeros(len(free), dtype)

    def newton(lam, qf):
        """Newton at load factor lam from qf: each pass linearises R at the iterate (its value
        is the residual tested) and, unless that is below tol, takes one BiCGSTAB step."""
        def cond(c):
            return ~c[2] & (c[0] <= max_newton)

        def body(c):
            k, x, _, _, kk = c
            r, jv = jax.linearize(lambda y: res(y, lam, *const), x)
            rn = jnp.linalg.norm(r)
            done = rn <= tol * scale
            # superlinear forcing, no tighter than a step to tol / 10 needs
            eta = jnp.clip(jnp.maximum(rn / scale, 0.1 * tol * scale / rn), 0.0, 1e-2)
            dx, kb, _ = bicgstab(jv, jnp.where(done, 0.0, -r), d, eta, maxiter)
            return k + 1, x + dx, done, rn, kk + kb

        k, qf, done, rn, kk = jax.lax.while_loop(
            cond, body, (0, qf, jnp.asarray(False), jnp.asarray(jnp.inf, dtype), 0))
        return k - 1, kk, qf, done

    def solve(_, qf_init):
        def step(c, i):
            k_tot, kk_tot, ok, qf = c
            k, kk, qf, done = newton((i + 1.0) / load_steps, qf)
            return (k_tot + k, kk_tot + kk, ok & done, qf), None

        (k_tot, kk_tot, ok, qf), _ = jax.lax.scan(
            step, (0, 0, jnp.asarray(True), qf_init), jnp.arange(load_steps, dtype=dtype))
        # custom_root's aux takes float tangents: the counts and flag travel as floats
        return qf, jnp.stack([k_tot.astype(dtype), kk_tot.astype(dtype), ok.astype(dtype)])

    def f(qf):
        return res(qf, one, system, q_c, lf)

    def tangent_solve(g, y):
        def inv(mv, v):
            return bicgstab(mv, v, d, adjoint_tol, maxiter)[0]
        return jax.lax.custom_linear_solve(g, y, inv, transpose_solve=inv)

    qf, aux = jax.lax.custom_root(f, qf0, solve, tangent_solve, has_aux=True)
    aux = jax.lax.stop_gradient(aux)
    k_tot, kk_tot, ok = aux[0].astype(int), aux[1].astype(int), aux[2] > 0
    q = jnp.reshape(q_c.at[free].set(qf), (n, 6))
    force = internal_force(scene, system, q, substeps)
    rn = jnp.linalg.norm(jnp.reshape(force, -1)[free] + lf)
    residual = jax.lax.stop_gradient(rn / scale)
    return NonlinearStaticSolution(q, force, residual, ok & (residual <= CHECK_FACTOR * tol),
                                   k_tot, kk_tot)


def solve_nonlinear_checked(scene, system, prescribed=None, load=None, tol=DEFAULT_NL_TOL,
                            **kw):
    """Host-side: check the scene, solve the non-linear problem (jitted) and raise
    StaticConvergenceError when Newton misses its tolerance."""
    check_scene(scene, system)
    free = free_dofs(system)
    sol = jax.jit(lambda s, p, f: solve_nonlinear_static(scene, s, free, p, f, tol, **kw))(
        system, prescribed, load)
    if not bool(sol.converged):
        raise StaticConvergenceError(f"non-linear static solve: relative residual "
                                     f"{float(sol.residual):.3g} > tol {tol:g} after "
                                     f"{int(sol.iterations)} Newton iterations")
    return sol
