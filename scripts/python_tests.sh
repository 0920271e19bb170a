#!/usr/bin/env bash
# Tests the bvhq Python package (crates/bvhq-py) as a user installs it: a fresh virtual
# environment, `pip install ./crates/bvhq-py` (maturin builds the abi3 wheel from this
# checkout), the debug CLI built for the comparison tests (passed to them as BVHQ_BIN), then
# pytest. Exits non-zero when any step or any test fails.
#
# Environment:
#   PYTHON             the interpreter that makes the environment (default: python3 on PATH)
#   BVHQ_PY_WORK       the folder for the environment (default: TARGET/python-tests)
#   CARGO_TARGET_DIR   the CLI's target folder (default: ./target); the extension is built in
#                      TARGET/python (BVHQ_PY_TARGET overrides) because it is its own workspace
#   PYTEST_ARGS        extra pytest arguments
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
python="${PYTHON:-python3}"
cli_target="${CARGO_TARGET_DIR:-$root/target}"
ext_target="${BVHQ_PY_TARGET:-$cli_target/python}"
work="${BVHQ_PY_WORK:-$cli_target/python-tests}"

echo "python_tests: $("$python" --version 2>&1), environment in $work"
rm -rf "$work/venv"
mkdir -p "$work"
if ! "$python" -m venv "$work/venv" 2>"$work/venv.log"; then
    # Debian's python3 without python3-venv has no ensurepip: make the environment with
    # virtualenv from PyPI instead.
    echo "python_tests: '$python -m venv' failed ($(tail -n 1 "$work/venv.log")); using virtualenv"
    rm -rf "$work/venv" "$work/virtualenv"
    "$python" -m pip install --quiet --target "$work/virtualenv" virtualenv
    PYTHONPATH="$work/virtualenv" "$python" -m virtualenv --quiet "$work/venv"
fi
py="$work/venv/bin/python"
"$py" -m pip install --quiet --upgrade pip
"$py" -m pip install --quiet "maturin>=1.5,<2" "numpy>=1.21" "pytest>=7"

echo "python_tests: building and installing the wheel (release profile of crates/bvhq-py)"
start=$(date +%s)
CARGO_TARGET_DIR="$ext_target" "$py" -m pip install --quiet "$root/crates/bvhq-py"
echo "python_tests: wheel installed in $(($(date +%s) - start)) s"

echo "python_tests: building the CLI for the comparison tests"
CARGO_TARGET_DIR="$cli_target" cargo build --quiet -p bvhq
bin="$cli_target/debug/bvhq"
if [ ! -x "$bin" ]; then
    echo "python_tests: $bin was not built" >&2
    exit 1
fi

# Run from the work folder so that the installed package is imported, not the source tree.
cd "$work"
# shellcheck disable=SC2086
BVHQ_BIN="$bin" "$py" -m pytest -q -p no:cacheprovider ${PYTEST_ARGS:-} "$root/crates/bvhq-py/tests"
