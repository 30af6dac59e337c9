# fpm-petsc: `make demo` and `make test` do everything on a fresh Debian 12 machine.
# `make install` installs what is missing (Debian packages, .venv, the package) and nothing else.

SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
PETSC_DIR ?= /usr/lib/petscdir/petsc3.18/x86_64-linux-gnu-real
export PETSC_DIR
export OMPI_ALLOW_RUN_AS_ROOT := 1
export OMPI_ALLOW_RUN_AS_ROOT_CONFIRM := 1
export OMPI_MCA_rmaps_base_oversubscribe := 1
MPIRUN := mpirun -n 2 --oversubscribe
DEBS := python3-petsc4py python3-mpi4py openmpi-bin python3-h5py-mpi python3-meshio \
        python3-numpy python3-scipy python3-matplotlib python3-pytest cython3 python3-venv \
        python3-setuptools python3-pip python3-dev gcc
STAMP := $(VENV)/.installed
SOURCES := setup.py $(wildcard src/*.c src/*.h src/*.pyx)

.PHONY: install demo test bench scaling validate stability study study-all clean check-paraview paraview-debs

install: $(STAMP)

$(VENV)/.debs:
	@missing=$$(for p in $(DEBS); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages: $$missing"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; \
	fi
	@[ -x $(PY) ] || /usr/bin/python3 -m venv --system-site-packages $(VENV)
	@touch $@

$(STAMP): $(VENV)/.debs $(SOURCES)
	$(PY) -m pip install --quiet --no-build-isolation --no-deps --no-index -e .
	@touch $@

demo: install
	$(PY) scripts/validate.py --cases dam_break --output out/demo --report-only

PYTEST := -m pytest -q --color=no -p no:cacheprovider tests

test: install
	@echo "== tests on 1 rank"
	$(PY) $(PYTEST)
	@echo "== tests on 2 ranks"
	timeout 900 $(MPIRUN) $(PY) $(PYTEST) -m "not serial"
	@echo "== parallel tests on 3 ranks"
	timeout 900 mpirun -n 3 --oversubscribe $(PY) $(PYTEST) -m "parallel and not serial"

bench: install
	$(PY) scripts/bench_pressure.py --output out/bench

# docs/scaling.md's runs: a step on 1 and 2 ranks (1e4 to 1e6 particles), the MPI traffic on 2 to 8
# ranks, management's choice, then the model (out/scaling/scaling.md).
scaling: install
	$(PY) scripts/scaling.py --particles 1e4 1e5 1.6e5 1e6 --ranks 1 2 --output out/scaling
	$(PY) scripts/scaling.py --particles 1e4 1e5 --ranks 2 3 4 8 --monitor --output out/scaling_counts
	$(PY) scripts/scaling.py --choose 1e3 1e4 1e5 --output out/scaling_counts
	$(PY) scripts/scaling.py --model --output out/scaling --records out/scaling_counts/scaling.json

validate: install
	$(PY) scripts/validate.py --output out/validation

# The short study (docs/accuracy-cost.md): both pressure solvers on the manufactured Poisson
# problem at four resolutions. `make study-all`: every study of studies/ in turn, each into
# out/studies/NAME (a study resumes where it stopped, and one with a failed variant, status 1,
# does not stop the rest; docs/accuracy-cost.md gives their times).
study: install
	$(VENV)/bin/fpm-petsc study studies/poisson_convergence.toml --output out/study

study-all: install
	for f in studies/*.toml; do \
	  $(VENV)/bin/fpm-petsc study $$f --output out/studies/$$(basename $$f .toml); \
	  status=$$?; [ $$status -le 1 ] || exit $$status; \
	done

# The hard cases of cases/hard/ on 2 ranks, judged by the checks of issue 10; the report is
# docs/stability.md (STABILITY_ARGS="--fast" for the fast subset, "--cases NAME ..." for some).
stability: install
	$(PY) scripts/stability.py --output out/stability $(STABILITY_ARGS)

# ParaView on the demo's run (the demo first if it has not run), apart from `make install` and
# `make test`: paraview is 430 MB installed, 176 Debian packages with what it pulls in. pvbatch
# opens particles.xdmf, checks every time step and field against the snapshots and renders the
# particles by pressure into PNGs; xvfb-run gives it the X display Debian's ParaView renders to.
# `make check-paraview PV_RUN=out/drop_circle PV_PNG=out/drop_circle/paraview.png` checks another
# run (which must exist); XVFB_RUN="xvfb-run -a -e xvfb.log" keeps Xvfb's own messages.
PV_DEBS := paraview xvfb
PV_RUN ?= out/demo/dam_break
PV_PNG ?= out/demo/paraview.png
XVFB_RUN ?= xvfb-run -a

paraview-debs:
	@missing=$$(for p in $(PV_DEBS); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages: $$missing"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; \
	fi

out/demo/dam_break/particles.xdmf:
	$(MAKE) --no-print-directory demo

check-paraview: paraview-debs $(PV_RUN)/particles.xdmf
	$(XVFB_RUN) pvbatch scripts/check_paraview.py $(PV_RUN)/particles.xdmf \
	  --png $(PV_PNG) --first-png $(PV_PNG:.png=_first.png)

clean:
	rm -rf build out $(VENV) fpm_petsc/kernels/_compiled*.so src/_compiled.c *.egg-info
