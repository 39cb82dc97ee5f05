#!/usr/bin/env bash
# The wheels the GPU machines' image lacks (see gpu_check.sh), for its Python 3.12, into .whl/ (ignored).
# Run here, where pip reaches PyPI; the GPU machine reaches nothing. Eclipse SUMO is left out: its two
# wheels (libsumo 86 MB, eclipse-sumo 73 MB in 1.28/1.29) are more than one device call carries (64 MiB),
# so gpu_check.sh drives the toy BEV env there unless libsumo is importable.
set -euo pipefail
cd "$(dirname "$0")/.."
rm -rf .whl && mkdir .whl
for package in eclipse-zenoh gymnasium farama-notifications zstandard; do
  python3 -m pip download --quiet --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
    -d .whl "$package"
done
du -sh .whl
