#!/usr/bin/env bash
# One command on a fresh machine: set up, then run the main job on the built-in default.
set -euo pipefail
cd "$(dirname "$0")"
./setup.sh
# the AG example of memo §3.1 end to end: genesis of AG and AG_SS20, then a dry triaxial test
# of each (1 MPa, load-unload at 1 %), the summary table and the gain factor. Run it again to
# resume after an interruption; --fresh starts over.
.venv/bin/jaxdem study configs/studies/ag.toml --out runs/ag_study "$@"
