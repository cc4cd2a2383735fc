#!/usr/bin/env bash
# One command on a fresh machine: set up, then run the main job on the built-in default.
set -euo pipefail
cd "$(dirname "$0")"
./setup.sh
# the AG material of memo §3.1: ~550 grains packed at 1 MPa in a servo-controlled vessel
.venv/bin/jaxdem genesis configs/materials/ag.toml --out runs/ag "$@"
