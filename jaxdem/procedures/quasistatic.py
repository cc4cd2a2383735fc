"""Is a quasi-static lab test run slowly enough to be quasi-static? Host checks (numpy only),
run before anything is traced or compiled.

Each check returns a list of warnings (str) for a test that runs but whose result depends on
the loading rate, and raises `jaxdem.validation.ConfigError` (naming the field, its value,
the limit and why) for one that cannot give a meaningful result.

Triaxial test (`check_triaxial`), per member:

* inertia number I = strain_rate d_mean sqrt(rho / P_c) (GDR MiDi, "On dense granular
  flows", Eur. Phys. J. E 14 (2004) 341; da Cruz et al., Phys. Rev. E 72 (2005) 021309):
  the ratio of the time a grain needs to rearrange under P_c to the time of the imposed
  deformation. Quasi-static for I < 1e-3 (`INERTIA_WARN`: above it, warn); dense inertial
  flow for 1e-3 < I < 1e-1; beyond I ~ 1e-1 (`INERTIA_LIMIT`: refused) the grains flow
  collisionally and no contact network, hence no modulus, exists. Measured here
  (benchmarks/results/triaxial_rate.md, AG at 1 MPa): MR +2.6 % at I = 4.4e-4 (0.5 /s, the
  shipped rate), +6 % at 8.8e-4, +13 % at 1.75e-3, +43 % at 3.5e-3, against 0.125 /s.
* stage duration against the P-wave transit time H / c_p of the specimen: a stage of
  strain |stage| cycle_strain at the strain rate lasts T = |stage| cycle_strain / rate. An
  elastic column loaded at a constant end velocity carries an end-to-end stress difference
  rho c v = M rate H / c against the mean M eps, i.e. a relative non-uniformity of about
  t_tr / T. Warn below `TRANSITS_WARN` = 20 transits (more than ~5 %); refuse below
  `TRIAXIAL_TRANSITS_LIMIT` = 1: both platens move, so a platen feels the specimen's answer
  (the waves meeting in the middle) only after H / c_p; a stage over by then measured the
  platens' wave impedance, not the specimen (and runs a handful of steps, which ends in
  "eps_a needs at least 3 point(s)"). c_p = sqrt(K / (phi rho)) from the Hertz-Mindlin
  effective-medium bulk modulus of a random packing of grains (Mavko, Mukerji & Dvorkin,
  The Rock Physics Handbook, 2nd ed. 2009, §5.4; Digby 1981, Walton 1987),
  K = [Z^2 phi^2 G^2 P_c / (18 pi^2 (1 - nu)^2)]^(1/3), with the grains' shear modulus G and
  Poisson's ratio nu, coordination Z = 5 and solid fraction phi = 0.6 (`COORDINATION`,
  `SOLID_FRACTION`: the AG specimens have Z 4.8-5.5 and phi 0.63, benchmarks/results/
  genesis.md). The shear stiffness is left out (M = K instead of K + 4G/3), so c_p is an
  under-estimate and the check errs towards warning: for AG at 1 MPa c_p = 375 m/s, while
  the measured MR ~ 220 MPa gives ~400 m/s.
* strain targets: the cumulative axial target (tension +) cumsum(stages) * cycle_strain
  must stay within |target| <= `STRAIN_LIMIT` = 0.2 (lab triaxial tests stop at 15 % axial
  strain, ASTM D4767 / D7181; the strains here are engineering strains of the walls and a
  first-order displacement gradient, and a target of -1 would turn the specimen inside out).

Grid SRT/MAT (`check_grid_test`): the clamp moves at `velocity`; the force is read at 1 %
(`GRID_READ_STRAIN`, or max_strain if smaller) and the stiffness fitted up to it. The load
reaches that strain in T = eps_r L / v, against the transit t_tr = L / c of an elastic wave
along the gauge L, c = sqrt(E / rho) with the grid's modulus (the beam E_g or the parallel-
bond E*_g) and the ball density rho_g (the rib balls fill less than the b x h prism the
stiffness acts on, so this c is low and t_tr high: the check errs towards warning). The
ratio T / t_tr = eps_r c / v does not depend on L. Warn below 20 transits; refuse below
`GRID_TRANSITS_LIMIT` = 2: one clamp holds, so the moving clamp feels the far clamp only
after a round trip 2 L / c, and before that its force is the rib's wave impedance rho c A v,
not its stiffness. Measured SRT SS20 F at 1 % against 0.1 m/s (beam 133.8 N, c = 1124 m/s /
PB 135.6 N, c = 858 m/s): at 14-19 transits +0.4 / +3.2 % (F) and -3.5 / -2.2 % (stiffness);
at 4-6 transits +7 / +12 %; at ~2 transits +47..55 %; at ~1 transit +80..115 %; 1000 m/s (0.01
transits) reports 5940 N. The default 0.1 m/s gives 112 (beam) and 86 (PB) transits.
ASM is a static test and is not checked.
"""
from __future__ import annotations

import numpy as np

from jaxdem import validation as V

INERTIA_WARN = 1e-3            # quasi-static regime I < 1e-3 [GDR MiDi 2004]
INERTIA_LIMIT = 1e-1           # collisional regime beyond I ~ 0.1 [GDR MiDi 2004]
TRANSITS_WARN = 20.0           # t_tr / T > 5 % end-to-end stress non-uniformity
TRIAXIAL_TRANSITS_LIMIT = 1.0  # both platens move: the answer returns after H / c_p
GRID_TRANSITS_LIMIT = 2.0      # one clamp moves: the answer returns after 2 L / c
STRAIN_LIMIT = 0.2             # |cumulative axial target strain|
COORDINATION = 5.0             # Z of the effective-medium estimate
SOLID_FRACTION = 0.6           # phi of the effective-medium estimate
GRID_READ_STRAIN = 0.01        # the SRT/MAT force is read at 1 % (memo)


def inertia_number(strain_rate, d_mean, density, pressure):
    """I = strain_rate d_mean sqrt(density / pressure) (GDR MiDi 2004)."""
    return float(strain_rate * d_mean * np.sqrt(density / pressure))


def granular_wave_speed(young, poisson, density, pressure, coordination=COORDINATION,
                        solid_fraction=SOLID_FRACTION):
    """P-wave speed (m/s) of a random packing of Hertz grains under `pressure`, from the
    Hertz-Mindlin effective-medium bulk modulus (Mavko et al. 2009, §5.4) without the shear
    term: sqrt(K / (phi rho)), K = [Z^2 phi^2 G^2 P / (18 pi^2 (1 - nu)^2)]^(1/3)."""
    g = young / (2.0 * (1.0 + poisson))
    z, phi = coordination, solid_fraction
    k = (z * z * phi * phi * g * g * pressure / (18.0 * np.pi ** 2 * (1.0 - poisson) ** 2)) ** (1 / 3)
    return float(np.sqrt(k / (phi * density)))


def bar_wave_speed(modulus, density):
    """c = sqrt(E / rho) (m/s), the longitudinal wave speed of a slender rib."""
    return float(np.sqrt(modulus / density))


def check_strain_targets(stages, cycle_strain, field="test.stages"):
    """Refuse a schedule whose cumulative axial target |cumsum(stages)| cycle_strain
    exceeds STRAIN_LIMIT. `field` is named in the error (the stages or the cycle strain)."""
    target = np.cumsum(np.asarray(stages, float)) * float(cycle_strain)
    k = int(np.argmax(np.abs(target)))
    if abs(target[k]) > STRAIN_LIMIT:
        raise V.ConfigError(
            f"{field}: stages {tuple(float(s) for s in stages)} x cycle_strain "
            f"{cycle_strain:g} reach a cumulative axial target strain {target[k]:+.4g} (stage {k}); "
            f"limit |target| <= {STRAIN_LIMIT}: lab triaxial tests end at 15 % axial strain "
            f"(ASTM D4767/D7181), the strains here are small-strain measures, and -1 would turn "
            f"the specimen inside out")
    return target


def check_triaxial_member(stages, cycle_strain, strain_rate, confinement, d_mean, density,
                          young, poisson, height, rate="test.strain_rate", strain="test.stages"):
    """Warnings (list of str) for one member's test; ConfigError for one that cannot be
    quasi-static. rate, strain: the names of the fields to blame (the strain rate; the
    stages or the cycle strain)."""
    check_strain_targets(stages, cycle_strain, strain)
    out = []
    i = inertia_number(strain_rate, d_mean, density, confinement)
    what = (f"inertia number I = strain_rate d_mean sqrt(rho / P_c) = {i:.3g} (strain_rate "
            f"{strain_rate:g} /s, d_mean {d_mean * 1e3:.3g} mm, rho {density:.4g} kg/m3, "
            f"P_c {confinement:.4g} Pa)")
    if i > INERTIA_LIMIT:
        raise V.ConfigError(
            f"{rate} = {strain_rate:g} /s: {what} is above {INERTIA_LIMIT:g}, the collisional "
            f"regime of granular flow (GDR MiDi 2004), where no quasi-static stress-strain "
            f"response exists; limit {rate} <= {strain_rate * INERTIA_LIMIT / i:.3g} /s "
            f"(quasi-static below {strain_rate * INERTIA_WARN / i:.3g} /s, I < {INERTIA_WARN:g})")
    if i > INERTIA_WARN:
        out.append(f"{rate} = {strain_rate:g} /s is not quasi-static: {what} is above "
                   f"{INERTIA_WARN:g} (GDR MiDi 2004); the response depends on the rate "
                   f"(AG: MR +13 % at I = 1.75e-3); quasi-static below "
                   f"{strain_rate * INERTIA_WARN / i:.3g} /s")
    c = granular_wave_speed(young, poisson, density, confinement)
    t_tr = height / c
    stage = float(np.min(np.abs(stages))) * cycle_strain
    n = stage / strain_rate / t_tr
    what = (f"the shortest stage ({stage:.3g} strain) lasts {stage / strain_rate:.3g} s = "
            f"{n:.3g} P-wave transit times of the specimen (H {height * 1e3:.4g} mm / c_p "
            f"{c:.4g} m/s = {t_tr:.3g} s)")
    if n < TRIAXIAL_TRANSITS_LIMIT:
        raise V.ConfigError(
            f"{rate} = {strain_rate:g} /s: {what}, fewer than {TRIAXIAL_TRANSITS_LIMIT:g}: the "
            f"stage is over before the platens feel the specimen (the waves from both platens "
            f"meet in the middle and return after H / c_p), so it measures wave impedance, not "
            f"the material; limit {rate} <= {stage / t_tr / TRIAXIAL_TRANSITS_LIMIT:.3g} /s "
            f"(quasi-static below {stage / t_tr / TRANSITS_WARN:.3g} /s, {TRANSITS_WARN:g} transits)")
    if n < TRANSITS_WARN:
        out.append(f"{rate} = {strain_rate:g} /s is not quasi-static: {what}, fewer than "
                   f"{TRANSITS_WARN:g}; the stress is non-uniform along the specimen by about "
                   f"{100 / n:.2g} %; quasi-static below {stage / t_tr / TRANSITS_WARN:.3g} /s")
    return out


def grain_properties(system):
    """The grains' number-mean diameter, density (mass / volume), Young's modulus, Poisson's
    ratio and the specimen height (extent along z) of a System (or member 0 of stacked
    ones); host numpy only."""
    from jaxdem.bodies import GRAIN
    b = system.bodies
    r, m, z = np.asarray(b.radius), np.asarray(b.mass), np.asarray(b.position)[..., 2]
    e, nu, g = np.asarray(b.young), np.asarray(b.poisson), np.asarray(b.group)
    if r.ndim == 2:
        r, m, z, e, nu, g = r[0], m[0], z[0], e[0], nu[0], g[0]
    sel = g == GRAIN
    if not sel.any():
        raise V.ConfigError("triaxial: the specimen holds no grain")
    r, m, z = r[sel], m[sel], z[sel]
    return dict(d_mean=float(2.0 * r.mean()), density=float(m.sum() / np.sum(4.0 / 3.0 * np.pi * r ** 3)),
                young=float(e[sel].mean()), poisson=float(nu[sel].mean()),
                height=float(np.max(z + r) - np.min(z - r)))


def material_config_properties(mcfg):
    """The same from a material config, before genesis: the grading's expected mean
    diameter and the vessel's initial height (an upper bound of the packed one)."""
    v = mcfg.vessel
    return dict(d_mean=mcfg.grading.expected_mean_diameter(), density=mcfg.grains.density,
                young=mcfg.grains.young, poisson=mcfg.grains.poisson,
                height=v.size[2] if v.kind == "polyaxial" else v.height)


def check_triaxial(test, members, props, say=None):
    """Warnings of every member (prefixed 'member k: ' when there are several); refusals
    raise ConfigError. A member's value equal to the test's is named 'test.<field>', any
    other 'member k: <field>'. props: `grain_properties` or `material_config_properties`;
    say: a name to print each warning under (None: silent)."""
    out = []
    for k, m in enumerate(members):
        tag = f"member {k}: " if len(members) > 1 else ""
        rate = "test.strain_rate" if m.strain_rate == test.strain_rate else f"member {k}: strain_rate"
        strain = "test.stages" if m.cycle_strain == test.cycle_strain else f"member {k}: cycle_strain"
        try:
            w = check_triaxial_member(test.stages, m.cycle_strain, m.strain_rate, m.confinement,
                                      rate=rate, strain=strain, **props)
        except V.ConfigError as exc:
            raise (V.ConfigError(f"{tag}{exc}") if tag and not str(exc).startswith(tag) else exc) from None
        out += [x if x.startswith(tag) else tag + x for x in w]
    _say(out, say)
    return out


def check_triaxial_config(cfg, members=None):
    """Refusals of a triaxial config before its material exists (genesis compiles): from the
    material config's grading, grains and vessel. A saved material (.h5) is checked once
    loaded (`check_triaxial` with `grain_properties`)."""
    from jaxdem.procedures.genesis import load_material_config
    from jaxdem.procedures.triaxial import default_test_member, is_material_file
    try:            # a saved or unreadable material: prepare_material loads it or says why
        if is_material_file(cfg.material_path):
            return []
        props = material_config_properties(load_material_config(cfg.material_path))
    except Exception:       # noqa: BLE001 (its own message comes from prepare_material)
        return []
    members = [default_test_member(cfg.test)] if members is None else list(members)
    return check_triaxial(cfg.test, members, props)


def grid_modulus(grid_cfg):
    """The rib's modulus: E*_g of a parallel-bonded grid, E_g of a beamed one."""
    from jaxdem.grid import PB_BIAXIAL
    return grid_cfg.emod if grid_cfg.kind == PB_BIAXIAL else grid_cfg.young


def check_tension_loading(velocity, max_strain, modulus, density, test="srt", prefix=""):
    """Warnings for a clamp pulled at `velocity` up to `max_strain` (SRT, MAT); ConfigError
    when the reading strain is reached in fewer than GRID_TRANSITS_LIMIT transits."""
    if modulus <= 0:
        return []
    c = bar_wave_speed(modulus, density)
    eps = min(GRID_READ_STRAIN, max_strain)
    n = eps * c / velocity
    name = f"{prefix}velocity"
    what = (f"the clamp reaches {eps * 100:g} % strain (where the force is read) in {n:.3g} "
            f"transit times of an elastic wave along the gauge (c = sqrt(E / rho) = {c:.4g} m/s, "
            f"E {modulus:.4g} Pa, rho {density:.4g} kg/m3)")
    quasi = eps * c / TRANSITS_WARN
    if n < GRID_TRANSITS_LIMIT:
        raise V.ConfigError(
            f"{name} = {velocity:g} m/s is too fast for the {test.upper()}: {what}, fewer than "
            f"{GRID_TRANSITS_LIMIT:g}: one clamp holds, so the moving clamp feels the other only "
            f"after a round trip, and before that its force is the rib's wave impedance, not its "
            f"stiffness; limit {name} <= {eps * c / GRID_TRANSITS_LIMIT:.3g} m/s (quasi-static "
            f"below {quasi:.3g} m/s, {TRANSITS_WARN:g} transits)")
    if n < TRANSITS_WARN:
        return [f"{name} = {velocity:g} m/s is not quasi-static for the {test.upper()}: {what}, "
                f"fewer than {TRANSITS_WARN:g}; the force is off by up to ~{100 / n:.2g} % "
                f"(SS20 SRT: +3 % and -2..-4 % stiffness at 14-19 transits); quasi-static below "
                f"{quasi:.3g} m/s"]
    return []


def check_grid_test(test, grid_cfg, tcfg, say=None):
    """Warnings of a grid calibration test (SRT, MAT; ASM is static: none); ConfigError for
    a pull too fast to mean anything. say: a name to print each warning under."""
    out = []
    if test in ("srt", "mat"):
        out = check_tension_loading(tcfg.velocity, tcfg.max_strain, grid_modulus(grid_cfg),
                                    grid_cfg.density, test)
    _say(out, say)
    return out


def _say(warnings, name):
    if name:
        for w in warnings:
            print(f"[{name}] warning: {w}", flush=True)
