#!/usr/bin/env bash
# Install PySPH 1.0b2, the measured peer (never a dependency of fpm-petsc), into its own
# virtual environment outside the checkout:
#
#   ${FPM_PEERS_DIR:-$HOME/.cache/fpm-petsc-peers}/pysph-venv    (or $PYSPH_VENV)
#
# Idempotent: does nothing when that environment already imports the pinned versions.
#
#   bash scripts/peers/install_pysph.sh            # install (about 8 minutes on 2 cores: compyle,
#                                                  # cyarray and PySPH are built from source)
#   bash scripts/peers/install_pysph.sh --warm     # also compile the kernels of the measured runs
#   bash scripts/peers/install_pysph.sh --check    # exit 0 when installed, 1 when not
#   bash scripts/peers/install_pysph.sh --force    # remove the environment and install again
#
# Needs: a python3 with venv/ensurepip and its C headers (Python.h), a C/C++ compiler, and PyPI.
# The python is $PYTHON, else /usr/bin/python3, else the python3 first on PATH, whichever has
# both. PySPH compiles each simulation's generated Cython kernels at its first run (into
# ~/.pysph/source); scripts/peers/pysph_runs.py leaves that out of its timings anyway.
set -euo pipefail

VENV="${PYSPH_VENV:-${FPM_PEERS_DIR:-$HOME/.cache/fpm-petsc-peers}/pysph-venv}"
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"

# The versions measured together (pip resolves nothing else for these). PySPH 1.0b2 supports
# Cython 3 (its kernels are declared noexcept); numpy 2 is what its build requires.
PYSPH_VERSION="1.0b2"
BUILD_PINS=(
    "numpy==2.4.6" "Cython==3.3.2" "mako==1.4.3" "Beaker==1.14.1" "pytools==2026.1.1"
    "setuptools" "wheel"
)
SOURCE_PINS=("cyarray==1.2" "compyle==0.9.1")

MODE="install"
WARM=0
for arg in "$@"; do
    case "$arg" in
        --check) MODE="check" ;;
        --force) MODE="force" ;;
        --warm) WARM=1 ;;
        -h|--help) sed -n '2,18p' "$0"; exit 0 ;;
        *) echo "install_pysph.sh: unknown argument $arg" >&2; exit 2 ;;
    esac
done

installed() {
    [ -x "$VENV/bin/python" ] && "$VENV/bin/python" - "$PYSPH_VERSION" <<'EOF' >/dev/null 2>&1
import sys
import cyarray, compyle, pysph, Cython, mako
import pysph.base.nnps, pysph.solver.application   # the compiled parts load
sys.exit(0 if pysph.__version__ == sys.argv[1] else 1)
EOF
}

pick_python() {
    local candidates=()
    [ -n "${PYTHON:-}" ] && candidates+=("$PYTHON")
    candidates+=(/usr/bin/python3 "$(command -v python3 || true)")
    for py in "${candidates[@]}"; do
        [ -n "$py" ] && [ -x "$py" ] || continue
        if "$py" - <<'EOF' >/dev/null 2>&1
import os, sys, sysconfig, venv, ensurepip
assert sys.version_info >= (3, 11)
assert os.path.exists(os.path.join(sysconfig.get_paths()["include"], "Python.h"))
EOF
        then echo "$py"; return 0; fi
    done
    return 1
}

warm() {
    # Compile (once, cached in ~/.pysph/source) the kernels of the runs pysph_runs.py measures.
    echo "install_pysph.sh: compiling the kernels of the measured runs (a few minutes)"
    OMP_NUM_THREADS=1 nice "$VENV/bin/python" "$HERE/pysph_runs.py" warm
}

if [ "$MODE" = "check" ]; then
    installed && { echo "PySPH $PYSPH_VERSION is installed in $VENV"; exit 0; }
    echo "PySPH $PYSPH_VERSION is not installed in $VENV"; exit 1
fi
if [ "$MODE" = "force" ]; then
    rm -rf "$VENV"
fi
if installed; then
    echo "install_pysph.sh: PySPH $PYSPH_VERSION already installed in $VENV"
    [ "$WARM" = 1 ] && warm
    exit 0
fi

command -v cc >/dev/null 2>&1 || command -v gcc >/dev/null 2>&1 || {
    echo "install_pysph.sh: no C compiler (gcc) found; PySPH builds and compiles at run time" >&2
    exit 1; }
command -v c++ >/dev/null 2>&1 || command -v g++ >/dev/null 2>&1 || {
    echo "install_pysph.sh: no C++ compiler (g++) found; PySPH's kernels are C++" >&2; exit 1; }
PY="$(pick_python)" || {
    echo "install_pysph.sh: no python3 (>= 3.11) with venv and Python.h; on Debian:" \
         "apt-get install python3-venv python3-dev" >&2
    exit 1; }

echo "install_pysph.sh: installing PySPH $PYSPH_VERSION into $VENV with $PY ($("$PY" -V 2>&1))"
rm -rf "$VENV"
mkdir -p "$(dirname "$VENV")"
"$PY" -m venv "$VENV"
PIP=("$VENV/bin/python" -m pip --disable-pip-version-check)
"${PIP[@]}" install --quiet --upgrade pip
"${PIP[@]}" install --quiet "${BUILD_PINS[@]}"
# Build the Cython packages against the pinned Cython and numpy, not whatever an isolated build
# would fetch: the kernels PySPH compiles at run time use the same Cython.
"${PIP[@]}" install --quiet --no-build-isolation "${SOURCE_PINS[@]}"
echo "install_pysph.sh: building PySPH (several minutes)"
nice "${PIP[@]}" install --quiet --no-build-isolation "pysph==$PYSPH_VERSION"

if ! installed; then
    echo "install_pysph.sh: PySPH was installed but does not import; see above" >&2
    exit 1
fi
"$VENV/bin/python" -c "import pysph, compyle, cyarray, Cython, numpy; print('install_pysph.sh: ' \
'PySPH', pysph.__version__, 'compyle', compyle.__version__, 'cyarray', cyarray.__version__, \
'Cython', Cython.__version__, 'numpy', numpy.__version__)"
[ "$WARM" = 1 ] && warm
exit 0
