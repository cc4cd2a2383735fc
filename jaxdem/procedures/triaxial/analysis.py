"""The response of a finished triaxial test: `analyse` (resilient modulus, deviator at the
peak, dilation onset, porosity, wet bridges; compression positive) from the per-step trace
and the records of one member."""
from __future__ import annotations

import numpy as np

from jaxdem import validation as V
from jaxdem.measure.response import (cycle_branches, dilation_onset, resilient_modulus,
                                     to_zero_deviator)


def _member(tree, member):
    return {k: (np.asarray(v)[:, member] if np.ndim(v) > 1 else np.asarray(v)) for k, v in tree.items()}


def _increasing(x, *ys):
    """Keep the points where x strictly increases (steps that did not move are dropped)."""
    keep = np.concatenate([[True], np.diff(np.maximum.accumulate(x)) > 0]) & (x >= np.maximum.accumulate(x))
    return (x[keep],) + tuple(y[keep] for y in ys)


def analyse(trace, rec, member=0):
    """Response of one member (compression positive). Wall-based, from the per-step trace:
    resilient modulus (secant and slope over the unload branch from the peak to zero
    deviator; the secant also over the whole unload stage), deviator stress at the peak
    strain, dilation onset. Measurement-based MR from the records (spheres' stress, grains'
    displacement-gradient strain; the last loading record stands for the peak). Porosity and
    wet bridges from the first loading record. The first two stages form the cycle.

    Essential, so a ConfigError if they cannot be computed (without them the test has no
    result): the cycle split, porosity and confinement, the peak strain and deviator, and
    the wall-based MR secant (`resilient_modulus_Pa`, the headline number). Optional, so
    reported unavailable, never raised: the slope fit, the whole-stage secant, the
    measurement-based MR (from the coarser records, every record_every steps: its unload
    branch may reach zero deviator within a record or two) and the dilation onset (also when
    not reached). Unavailable means the value None and a `<key>_unavailable` entry with the
    reason (jaxdem.measure.response). The dict is strict JSON: no nan or inf."""
    from jaxdem.measure.response import json_safe, mark_unavailable
    tr, r = _member(trace, member), _member(rec, member)
    on = tr["stage"] >= 0
    load, unload = cycle_branches(tr["stage"][on])
    eps_a, q, eps_v = -tr["eps_a"][on], -tr["sigma_d"][on], -tr["eps_v"][on]
    try:
        mr = resilient_modulus(*to_zero_deviator(eps_a[unload], q[unload]))
    except V.ConfigError as exc:
        raise V.ConfigError(f"analyse (member {member}): the wall-based resilient modulus, the "
                            f"test's result, cannot be computed from the per-step trace: {exc}") from exc
    ron = r["stage"] >= 0
    first = np.nonzero(ron)[0][0]
    peak = np.nonzero(on)[0][load][-1]
    out = dict(
        porosity=float(r["porosity"][first]),
        confinement_Pa=float(-r["sigma_r"][first]),
        peak_axial_strain=float(eps_a[load][-1]),
        deviator_at_peak_Pa=float(q[load][-1]),
        lateral_stress_at_peak_Pa=float(-tr["sigma_r"][peak]),
        max_servo_error_loading=float(np.max(tr["servo_error"][on])),
        resilient_modulus_Pa=float(mr.secant), resilient_modulus_slope_Pa=float(mr.slope))
    if "slope" in mr.unavailable:
        mark_unavailable(out, "resilient_modulus_slope_Pa", mr.unavailable["slope"])
    out["resilient_modulus"] = mr.to_dict()

    def optional(keys, compute, what):
        """out[keys] = compute(), or each marked unavailable with the ConfigError's reason."""
        try:
            out.update(zip(keys, compute()))
        except V.ConfigError as exc:
            for k in keys:
                mark_unavailable(out, k, f"{what}: {exc}")

    optional(["resilient_modulus_whole_stage_Pa"],
             lambda: [resilient_modulus(eps_a[unload], q[unload]).secant],
             "wall-based unload stage")

    def measured():
        _, runload = cycle_branches(r["stage"][ron])
        ms, me = r["meas_stress"][ron], r["meas_strain"][ron]
        q_meas = -(ms[:, 2, 2] - 0.5 * (ms[:, 0, 0] + ms[:, 1, 1]))
        m = resilient_modulus(*to_zero_deviator(-me[runload, 2, 2], q_meas[runload]))
        return [m.secant, m.to_dict()]
    optional(["resilient_modulus_measured_Pa", "resilient_modulus_measured"], measured,
             "measurement-based unload branch of the records (peak record to zero deviator)")

    e_load, v_load = _increasing(eps_a[load], eps_v[load])
    window = max(5, 2 * (len(e_load) // 100) + 1)       # ~2 % of the branch, odd
    optional(["dilation"], lambda: [dilation_onset(e_load, v_load, window=window)],
             "wall-based loading branch")
    dil = out.pop("dilation")
    if dil is None:                      # could not be computed: both keys unavailable
        why = out.pop("dilation_unavailable")
        for k in ("dilation_onset_strain", "dilation_reached"):
            mark_unavailable(out, k, why)
    else:
        out["dilation_onset_strain"] = float(dil.strain)
        out["dilation_reached"] = bool(dil.reached)
        if not dil.reached:              # a result, not a failure; still no onset strain
            mark_unavailable(out, "dilation_onset_strain", dil.unavailable["strain"])
    out.update(
        volumetric_strain_at_peak=float(eps_v[load][-1]),
        wet_bridges_start=int(r["wet_bridges"][first]),
        wet_bridges_end=int(r["wet_bridges"][-1]),
        steps=int(tr["step"][-1]), loading_steps=int(on.sum()))
    for k, v in list(out.items()):      # strict JSON: a stray nan/inf is unavailable too
        if isinstance(v, float) and not np.isfinite(v):
            mark_unavailable(out, k, f"not finite ({v!r})")
    return json_safe(out)
