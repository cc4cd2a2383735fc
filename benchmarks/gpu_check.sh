#!/usr/bin/env bash
# GPU check of jaxdem: set up the CUDA build of the pinned jax, print jax.devices(), run the
# GPU-relevant test tier, time throughput and batching, write ONE results file.
#
#   bash benchmarks/gpu_check.sh            # on a machine with an NVIDIA GPU, from anywhere
#   bash benchmarks/gpu_check.sh --smoke    # tiny sizes on CPU, no install, < ~3 min
#   GPU_CHECK_SMOKE=1 bash benchmarks/gpu_check.sh      # the same
#   GPU_CHECK_OUT=DIR   where the results go (default benchmarks/results; smoke: a temp folder)
#
# Writes benchmarks/results/gpu_check.json and gpu_check.md (smoke: $GPU_CHECK_OUT or a fresh
# /tmp/gpu_check_smoke.* folder); stage logs and stage JSON files in benchmarks/_work/gpu_check
# (smoke: next to the results). Every stage runs under `timeout`; a stage that fails or hangs is
# recorded (status, rc) and the script goes on. Total budget 520 s (+ at most 5 s of kill
# grace and the 15 s report: the whole run stays under 9 min on an H100 even if stages hang):
# a stage gets min(its budget, what is left less 15 s for the report) and is skipped when
# under 10 s is left.
#
# Per-stage budget (s), full run on an H100 / smoke on CPU:
#   setup        130 / 20    venv if missing (pip -e .[test]), pip install "jax[cuda12]==<pin>"
#   env           30 / 20    jax.devices(), versions, nvidia-smi
#   tests_main    90 / 45    tests/test_contact_laws.py test_neighbors.py
#                            test_batch_grad_precision.py (-n 0, default tier)
#                            (smoke: one test of test_contact_laws.py)
#   tp_50000      55 / 40    throughput.py scene, float32, default device (smoke: N = 500)
#   tp_200000     50 / --    (smoke: not run)
#   batch         60 / 50    16 vmapped AG-size packings vs 1 alone, fixed steps (smoke: 2)
#   tp_1000000   150 / --    (smoke: not run) at least 90 s (what is left of the 505 s);
#                            on 2 CPU cores its setup alone took 121 s and XLA constant-folds
#                            a reduce over an iota of N for ~25 s while compiling
#   tp_cpu_50000  45 / 40    CPU baseline of the throughput cases (JAX_PLATFORMS=cpu; smoke: 500)
#   tests_two_body 60 / --   tests/test_two_body.py, only if time is left (~130 s of CPU time
#                            on 2 cores: on the GPU likely cut short, counts then from its log)
#   genesis       90 / 60    genesis of ag.toml, 16 members vs 1, one chunk (smoke: 2, skipped
#                            when the deadline is near)
#   report        15 / 15
# setup..tp_1000000 sum to 505 s = 520 - 15 (report) with tp_1000000 at 90 s: they always get
# their budget. The late stages (tp_cpu, two_body, genesis; 195 s more) run only on the
# time the early ones leave (an installed venv makes setup take seconds).
set -u
cd "$(dirname "$0")/.."
ROOT=$(pwd)
T0=$SECONDS
SMOKE=${GPU_CHECK_SMOKE:-0}
for a in "$@"; do
  case "$a" in
    --smoke) SMOKE=1 ;;
    -h|--help) sed -n '2,38p' "$0"; exit 0 ;;
    *) echo "unknown argument $a" >&2; exit 2 ;;
  esac
done
if [ "$SMOKE" = 1 ]; then
  DEADLINE=180
  RESULTS=${GPU_CHECK_OUT:-$(mktemp -d /tmp/gpu_check_smoke.XXXXXX)}
  WORK=$RESULTS/work
else
  DEADLINE=520
  RESULTS=${GPU_CHECK_OUT:-$ROOT/benchmarks/results}
  WORK=$ROOT/benchmarks/_work/gpu_check
fi
rm -rf "$WORK"
mkdir -p "$WORK" "$RESULTS"
STAGES=$WORK/stages.tsv
: > "$STAGES"
REPORT_RESERVE=15
echo "gpu_check: smoke=$SMOKE, results -> $RESULTS, logs -> $WORK, budget ${DEADLINE} s"

py() {  # the project's venv python if there is one
  if [ -x "$ROOT/.venv/bin/python" ]; then echo "$ROOT/.venv/bin/python"; else command -v python3; fi
}

# run_stage NAME BUDGET CMD...: run CMD under timeout, log to $WORK/NAME.log, record a row
run_stage() {
  local name=$1 budget=$2; shift 2
  local left=$(( DEADLINE - (SECONDS - T0) - REPORT_RESERVE ))
  local limit=$(( budget < left ? budget : left ))
  if [ "$limit" -lt 10 ]; then
    printf '%s\t%s\t0\t%s\t%s\n' "$name" "-1" "$budget" "skipped (no time left)" >> "$STAGES"
    echo "== $name: skipped, ${left} s left"
    return 0
  fi
  echo "== $name (limit ${limit} s)"
  local t=$SECONDS rc status
  timeout -k 5 "$limit" "$@" > "$WORK/$name.log" 2>&1
  rc=$?
  case $rc in
    0) status=ok ;;
    124|137) status="timeout (${limit} s)" ;;
    *) status="failed (rc $rc)" ;;
  esac
  printf '%s\t%s\t%s\t%s\t%s\n' "$name" "$rc" "$(( SECONDS - t ))" "$limit" "$status" >> "$STAGES"
  tail -n 8 "$WORK/$name.log" | sed 's/^/   /'
  echo "   -> $status in $(( SECONDS - t )) s"
  return 0
}

# ---- (a) setup: runs as its own process (under timeout) -----------------------------------
stage_setup() {
  local pin installed reach msg ok=false attempted=false rc=0 cmd=""
  pin=$(sed -n 's/^[[:space:]]*"jax==\([0-9][0-9.]*\)".*/\1/p' pyproject.toml | head -n 1)
  if [ -x .venv/bin/python ]; then
    installed=$(.venv/bin/python -c 'import jax; print(jax.__version__)' 2>/dev/null || echo none)
  else
    installed=none
  fi
  [ -n "$pin" ] || pin=$installed
  echo "pinned jax (pyproject.toml): $pin; installed in .venv: $installed"
  write_setup() {  # the record of this stage, written before pip starts and again at the end
    PIN="$pin" BEFORE="$installed" AFTER="${1:-}" PLUGIN="${2:-}" OK="$ok" ATT="$attempted" \
    MSG="$msg" CMD="$cmd" REACH="${reach:-not probed}" RC="$rc" "$(py)" - "$WORK/setup.json" <<'EOF'
import json, os, sys
e = os.environ
json.dump(dict(pinned=e["PIN"], attempted=e["ATT"] == "true", ok=e["OK"] == "true",
               message=e["MSG"], command=e["CMD"], pip_rc=int(e["RC"]), pypi_reachable=e["REACH"],
               jax_before=e["BEFORE"], jax_after=e["AFTER"], cuda_plugin_after=e["PLUGIN"]),
          open(sys.argv[1], "w"), indent=1)
EOF
  }
  if [ "$SMOKE" = 1 ]; then
    msg="smoke: no install (would run: pip install \"jax[cuda12]==$pin\")"
  else
    reach=$("$(py)" -c 'import urllib.request as u; u.urlopen("https://pypi.org/simple/jax/", timeout=8); print("yes")' 2>/dev/null || echo no)
    [ "$reach" = yes ] || echo "PyPI NOT reachable from this machine: pip can only use its caches / find-links"
    local gpu_ok
    gpu_ok=$(.venv/bin/python -c 'import jax, importlib.metadata as m; print(jax.devices()[0].platform == "gpu" and m.version("jax-cuda12-plugin") == jax.__version__)' 2>/dev/null || echo False)
    if [ "$gpu_ok" = True ] && [ "$installed" = "$pin" ]; then
      msg="jax $pin with the CUDA 12 plugin already installed and on the GPU: no install"
      ok=true
    else
      attempted=true
      cmd="pip install jax[cuda12]==$pin"
      msg="install started but did not finish (stage cut short?): $cmd"
      write_setup
      local pipopt="-q"
      [ "$reach" = yes ] || pipopt="-q --retries 0 --timeout 10"
      if [ ! -x .venv/bin/python ]; then
        echo "no .venv: creating it (python3 -m venv, then pip install -e .[test] with jax[cuda12]==$pin)"
        python3 -m venv .venv
        cmd="pip install -e .[test] jax[cuda12]==$pin"
        .venv/bin/python -m pip install $pipopt -e ".[test]" "jax[cuda12]==$pin"
        rc=$?
      else
        cmd="pip install jax[cuda12]==$pin"
        .venv/bin/python -m pip install $pipopt "jax[cuda12]==$pin"
        rc=$?
      fi
      if [ $rc = 0 ]; then ok=true; msg="installed: $cmd"
      else msg="INSTALL FAILED (rc $rc; PyPI reachable: $reach): $cmd; going on with the jax that is there"; fi
    fi
  fi
  echo "$msg"
  echo "installed now:"
  "$(py)" -m pip list 2>/dev/null | grep -i -E '^(jax|jaxlib|jax-cuda12|jax_cuda12|nvidia-)' | sed 's/^/   /'
  local after plugin
  after=$("$(py)" -c 'import jax; print(jax.__version__)' 2>/dev/null || echo none)
  plugin=$("$(py)" -c 'import importlib.metadata as m; print(m.version("jax-cuda12-plugin"))' 2>/dev/null || echo none)
  if [ "$SMOKE" != 1 ]; then
    local plat
    plat=$("$(py)" -c 'import jax; print(jax.devices()[0].platform)' 2>/dev/null || echo "jax import failed")
    msg="$msg; jax $after, cuda plugin $plugin, jax platform now: $plat"
    echo "jax $after, jax-cuda12-plugin $plugin, jax.devices()[0].platform: $plat"
  fi
  write_setup "$after" "$plugin"
  [ "$ok" = true ] || [ "$SMOKE" = 1 ]
}

export -f stage_setup py
export SMOKE WORK ROOT

run_stage setup "$([ "$SMOKE" = 1 ] && echo 20 || echo 130)" bash -c 'cd "$ROOT" && stage_setup'
PY=$(py)
echo "python: $PY"
export PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}"
export PYTHONUNBUFFERED=1
if [ "$SMOKE" = 1 ]; then
  export JAX_PLATFORMS=cpu
else
  # XLA's persistent cache: a rerun on the same machine skips the ~90 small compiles of each
  # case's neighbor-list setup (first runs report the compile times, reruns far less)
  export JAX_COMPILATION_CACHE_DIR=${JAX_COMPILATION_CACHE_DIR:-$ROOT/benchmarks/_work/jax_cache}
  export JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=0.5
fi

# ---- (b) devices -----------------------------------------------------------------------------
SMI=$(timeout 20 nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>/dev/null | head -n 4 | tr '\n' ';')
run_stage env "$([ "$SMOKE" = 1 ] && echo 20 || echo 30)" "$PY" benchmarks/gpu_check.py env "$WORK/env.json"

# ---- (c) tests -------------------------------------------------------------------------------
if [ "$SMOKE" = 1 ]; then
  MAIN_TESTS="tests/test_contact_laws.py::test_hertz_no_tension_and_no_force_in_gap"
else
  MAIN_TESTS="tests/test_contact_laws.py tests/test_neighbors.py tests/test_batch_grad_precision.py"
fi
PYTEST_OPTS="-n 0 -v -p no:cacheprovider"
# shellcheck disable=SC2086
run_stage tests_main "$([ "$SMOKE" = 1 ] && echo 45 || echo 90)" \
  "$PY" -m pytest $PYTEST_OPTS --junitxml="$WORK/junit_main.xml" $MAIN_TESTS

# ---- (d) throughput and batch ------------------------------------------------------------------
if [ "$SMOKE" = 1 ]; then
  SIZES="500"; CPU_N=500; TP_STEPS=40; B_MEMBERS=2; B_STEPS=40; G_ARGS="--members 2 --steps 50 --check-every 50"
else
  SIZES="50000 200000 1000000"; CPU_N=50000; TP_STEPS=500; B_MEMBERS=16; B_STEPS=500; G_ARGS="--members 16 --steps 500"
fi
tp_case() {  # tp_case N BUDGET
  run_stage "tp_$1" "$2" "$PY" benchmarks/gpu_check.py throughput "$WORK/tp_$1.json" --n "$1" --steps $TP_STEPS
}
for n in $SIZES; do
  case $n in 1000000) ;; 200000) tp_case "$n" 50 ;; *) tp_case "$n" $([ "$SMOKE" = 1 ] && echo 40 || echo 55) ;; esac
done
run_stage batch "$([ "$SMOKE" = 1 ] && echo 50 || echo 60)" \
  "$PY" benchmarks/gpu_check.py batch "$WORK/batch.json" --members $B_MEMBERS --steps $B_STEPS
# the largest case last of the main ones: it gets at least 90 s and whatever setup left over
case " $SIZES " in *" 1000000 "*) tp_case 1000000 150 ;; esac
run_stage "tp_cpu_$CPU_N" "$([ "$SMOKE" = 1 ] && echo 40 || echo 45)" \
  env JAX_PLATFORMS=cpu "$PY" benchmarks/gpu_check.py throughput "$WORK/tp_cpu_$CPU_N.json" \
  --n "$CPU_N" --steps $(( TP_STEPS / 5 > 20 ? TP_STEPS / 5 : 20 ))
if [ "$SMOKE" != 1 ]; then
  run_stage tests_two_body 60 "$PY" -m pytest $PYTEST_OPTS --junitxml="$WORK/junit_two_body.xml" tests/test_two_body.py
fi
# shellcheck disable=SC2086
run_stage genesis "$([ "$SMOKE" = 1 ] && echo 60 || echo 90)" \
  "$PY" benchmarks/gpu_check.py genesis "$WORK/genesis.json" $G_ARGS

# ---- (e) report ------------------------------------------------------------------------------
TOTAL=$(( SECONDS - T0 ))
GROUPS_JSON="{\"main\": \"$MAIN_TESTS\"$([ "$SMOKE" != 1 ] && echo ', "two_body": "tests/test_two_body.py"')}"
SMI="$SMI" TOTAL="$TOTAL" DL="$DEADLINE" GJ="$GROUPS_JSON" CMDLINE="bash benchmarks/gpu_check.sh $*" \
CACHE="${JAX_COMPILATION_CACHE_DIR:-}" \
"$PY" - "$WORK/meta.json" <<'EOF'
import json, os, sys
e = os.environ
groups = {k: v.split() for k, v in json.loads(e["GJ"]).items()}
json.dump(dict(nvidia_smi=e["SMI"] or None, total_s=float(e["TOTAL"]), deadline_s=int(e["DL"]),
               command=e["CMDLINE"].strip(), test_groups=groups,
               compilation_cache=e["CACHE"] or None), open(sys.argv[1], "w"), indent=1)
EOF
SM=""; [ "$SMOKE" = 1 ] && SM="--smoke"
timeout -k 5 $REPORT_RESERVE "$PY" benchmarks/gpu_check.py report "$WORK" "$RESULTS" $SM \
  || echo "REPORT FAILED: the stage logs are in $WORK"
echo "gpu_check: done in $(( SECONDS - T0 )) s; results: $RESULTS/gpu_check.json, $RESULTS/gpu_check.md"
