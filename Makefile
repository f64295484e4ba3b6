# pisph: the README's two commands are `make run` and `make test`.
VENV    ?= .venv
PY      := $(VENV)/bin/python
NP      ?= 2
# Open MPI refuses root without these (CI runs as root); oversubscribe allows more ranks than cores.
export OMPI_ALLOW_RUN_AS_ROOT=1
export OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
export OMPI_MCA_rmaps_base_oversubscribe=1
export NUMBA_CACHE_DIR ?= $(CURDIR)/.numba_cache
MPIRUN  ?= mpirun --oversubscribe -n

.PHONY: setup run test test-slow lint bench peers-setup peers clean

setup:
	@tools/setup.sh

run: setup
	$(MPIRUN) $(NP) $(VENV)/bin/pisph run cases/cylinder_scour_demo.toml --overwrite
	$(VENV)/bin/pisph post runs/cylinder_scour_demo

lint: setup
	$(VENV)/bin/ruff check .

MPITEST := $(PY) -m pytest -q -p no:cacheprovider --color=no tests/mpi
# a rank that leaves a collective call alone hangs the others: stop a stuck MPI suite instead of CI
HANG    := timeout --kill-after=10 900

test: setup lint
	$(PY) -m pytest -q tests
	$(HANG) $(MPIRUN) 2 $(MPITEST)
	$(HANG) $(MPIRUN) 3 $(MPITEST) -k "hydrostatic_2d or halo or restart or erosion or deposition or scene_start or linalg"

# the runs of many minutes left out of `make test` (the coarse and the laminar cylinder cases on 2 ranks,
# ~6 min here on 2026-12-25, and the dam break at dx = 0.01 m, ~4 min)
test-slow: setup
	$(PY) -m pytest -q -m long tests/physics

bench: setup
	$(PY) benchmarks/throughput.py

# pisph beside PySPH (its own venv, .peers-venv): the dam break and Taylor-Green, interleaved (~20 min)
peers-setup:
	@benchmarks/peers/setup.sh

peers: setup peers-setup
	$(PY) benchmarks/peers/dam_break.py
	$(PY) benchmarks/peers/taylor_green.py

clean:
	rm -rf runs .numba_cache .pytest_cache
