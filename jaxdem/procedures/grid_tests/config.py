"""Loading of the grid calibration tests: GridTestConfig (the [tests] tables of a grid TOML),
MEMO_OUTPUTS (the outputs a memo target may name), load_test_setup, GridTestError."""
from __future__ import annotations

import dataclasses

from jaxdem import validation as V
from jaxdem.grid import load_grid_config
from jaxdem.simulate import ConvergenceError


class GridTestError(ConvergenceError):
    """A grid test did not reach its strain or equilibrium within max_steps; `.sim` holds
    the state, `.path` where run_grid_test saved it."""

    def __init__(self, msg, sim=None, path=None):
        self.sim, self.path = sim, path
        super().__init__(msg + (f"; state saved to {path}" if path else ""))


TESTS = ("srt", "asm", "mat")


@dataclasses.dataclass(frozen=True)
class GridTestConfig:
    """Loading of the calibration tests (SI). Defaults: memo values where it gives them.

    velocity: clamp speed for SRT/MAT (m/s) [PROP: quasi-static, checked by halving it];
    max_strain: SRT/MAT extension reached (the memo reads the force at 1 %);
    asm_force: F per loaded rib (N); asm_radius: target radius of the loaded balls (m);
    equilibrium: average-ratio limit for ASM; beam_length: 'centre' (centre distance) or
    'radii' (R1 + R2) [PROP, docs/model.md §4]; samples: points on the recorded curve;
    memo_output, memo_value: the memo's value of one of the test's outputs (MEMO_OUTPUTS,
    SI units), marked on the test's figure ('' / 0: none).
    """
    velocity: float = 0.1
    max_strain: float = 0.012
    asm_force: float = 5.9
    asm_radius: float = 0.0127
    equilibrium: float = 1e-5
    max_steps: int = 2_000_000
    beam_length: str = "centre"
    samples: int = 48
    precision: str = "float64"
    memo_output: str = ""
    memo_value: float = 0.0

    def __post_init__(self):
        V.check_positive("velocity", self.velocity)
        V.check_range("max_strain", self.max_strain, 0.0, 0.2, lo_open=True)
        V.check_positive("asm_force", self.asm_force)
        V.check_positive("asm_radius", self.asm_radius)
        V.check_range("equilibrium", self.equilibrium, 0.0, 1.0, True, True)
        V.check_int("max_steps", self.max_steps, lo=1)
        V.check_choice("beam_length", self.beam_length, ("centre", "radii"))
        V.check_int("samples", self.samples, lo=4)
        V.check_choice("precision", self.precision, ("float32", "float64"))
        if self.memo_output:
            V.check_positive("memo_value", self.memo_value)


# the outputs of each test a memo target may name (GridTestConfig.memo_output)
MEMO_OUTPUTS = {"srt": ("force_at_1pct_N", "stiffness_N_per_m"),
                "mat": ("force_at_1pct_N", "stiffness_N_per_m", "effective_modulus_Pa"),
                "asm": ("stiffness_Nm_per_deg", "rotation_deg")}


def load_test_setup(path, test):
    """(GridSetConfig, GridTestConfig) for `test` from a grid TOML: the variant named like
    the test when the file has one, and the [tests.<test>] table (or [tests]) for loading."""
    V.check_choice("test", test, TESTS)
    from jaxdem import config as C
    raw = C.read_toml(path)
    p = C.Problems(path)
    variants = raw.get("variants", {})
    variant = test if isinstance(variants, dict) and test in variants else None
    grid_cfg = None
    with p.collect():                      # the grid part: the whole file, every variant
        grid_cfg = load_grid_config(path, variant)
    # [tests]: keys common to every test and a [tests.<test>] table per test; all three
    # tests' set-ups are checked, whichever is loaded
    tests = raw.get("tests", {})
    if not isinstance(tests, dict):
        p.add(f"tests must be a table ([tests]); got {C.describe(tests)}")
        tests = {}
    fields = [f.name for f in dataclasses.fields(GridTestConfig)]
    common = {}
    for k, v in tests.items():
        if k in TESTS:
            if not isinstance(v, dict):
                p.add(f"tests.{k} must be a table ([tests.{k}]); got {C.describe(v)}")
        elif k in fields:
            common[k] = v
        else:
            p.add(C.unknown(f"tests.{k}", v, k, fields + list(TESTS), "tests"))
    out = {}
    owns = {t: tests.get(t) if isinstance(tests.get(t), dict) else {} for t in TESTS}
    # a common key that every test's own table overrides is checked on its own (else a bad
    # value there would pass unseen)
    shadowed = {k: v for k, v in common.items() if all(k in owns[t] for t in TESTS)}
    if shadowed:
        C.from_table(GridTestConfig, shadowed, "tests", p, where={k: f"tests.{k}" for k in shadowed})
    for t in TESTS:
        own = owns[t]
        where = {**{k: f"tests.{k}" for k in common}, **{k: f"tests.{t}.{k}" for k in own}}
        out[t] = C.from_table(GridTestConfig, {**common, **own}, f"tests.{t}", p, where=where)
        memo = getattr(out[t], "memo_output", "")
        if memo and memo not in MEMO_OUTPUTS[t]:
            p.add(f"{where.get('memo_output', f'tests.{t}.memo_output')}: '{memo}' is not an "
                  f"output of the {t.upper()}; choose one of {', '.join(MEMO_OUTPUTS[t])}")
    p.raise_if_any()
    return grid_cfg, out[test]
