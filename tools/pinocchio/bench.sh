#!/usr/bin/env bash
# Times the Rust model's compute_all (M + g + C q̇ + J, criterion) and Pinocchio's
# computeAllTerms (C++) on this machine in one run and prints both with the ratio.
#
# Needs: a Python with `pin` and `numpy` (PYTHON, default python3), g++, Eigen headers
# (Debian: libeigen3-dev), cargo. Pinocchio's C++ library and headers come from the
# `pin` wheel; the model is handed over as text because the wheel lacks urdfdom's headers.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../.." && pwd)"
python="${PYTHON:-python3}"

prefix="$("$python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')/cmeel.prefix"
if [[ ! -d "$prefix/include/pinocchio" ]]; then
  echo "bench.sh: no Pinocchio headers under $prefix; install the wheel with: $python -m pip install pin" >&2
  exit 1
fi
eigen_cflags="$(pkg-config --cflags eigen3 2>/dev/null || echo -I/usr/include/eigen3)"

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

echo "== building the Pinocchio benchmark" >&2
"$python" "$here/golden.py" save-model "$work/iiwa14.txt"
# shellcheck disable=SC2086 # eigen_cflags is a list of flags
g++ -std=c++17 -O3 -DNDEBUG \
  -DBOOST_MPL_LIMIT_LIST_SIZE=30 -DBOOST_MPL_LIMIT_VECTOR_SIZE=30 -DBOOST_MPL_CFG_NO_PREPROCESSED_HEADERS \
  -DBOOST_FUSION_INVOKE_MAX_ARITY=12 -DPINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION \
  -DPINOCCHIO_WITH_COLLISION -DPINOCCHIO_WITH_HPP_FCL \
  $eigen_cflags -I"$prefix/include" "$here/bench_all_terms.cpp" \
  -L"$prefix/lib" -Wl,-rpath,"$prefix/lib" -lpinocchio_default -lboost_serialization \
  -o "$work/bench_all_terms"

echo "== Pinocchio computeAllTerms" >&2
pinocchio_ns="$("$work/bench_all_terms" "$work/iiwa14.txt")"

echo "== Rust compute_all (criterion, release)" >&2
cd "$root"
cargo bench -p common --bench model -- compute_all >&2
target="$(cargo metadata --format-version 1 --no-deps | "$python" -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')"
rust_ns="$("$python" -c 'import json, sys; print(round(json.load(open(sys.argv[1]))["median"]["point_estimate"], 1))' \
  "$target/criterion/compute_all/new/estimates.json")"

echo
printf '%-46s %10s\n' "M + g + C(q,qd)qd + J, 7-DoF iiwa 14" "ns/call"
printf '%-46s %10s\n' "common::model::RobotModel::compute_all" "$rust_ns"
printf '%-46s %10s\n' "pinocchio::computeAllTerms" "$pinocchio_ns"
"$python" -c 'import sys; r, p = map(float, sys.argv[1:]); print(f"ratio ours / Pinocchio: {r / p:.2f}")' "$rust_ns" "$pinocchio_ns"
