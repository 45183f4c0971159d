# photopose: `make demo` and `make test` do all the set-up on a fresh Debian 12 machine (as root).
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
BUILD := build/py
STAMPS := build/stamps
export CMAKE_BUILD_PARALLEL_LEVEL ?= $(shell nproc)

APT_PACKAGES := build-essential cmake ninja-build pkg-config git \
  libeigen3-dev libopencv-dev libceres-dev libgtest-dev \
  libaravis-dev libusb-1.0-0-dev aravis-tools libmodbus-dev \
  socat iproute2 util-linux libpng-dev

.PHONY: all deps venv build test test-cpp test-py demo bench clean

all: build

# Debian packages: installed only when one is missing, so repeated runs stay fast.
$(STAMPS)/deps: Makefile
	@mkdir -p $(STAMPS)
	@missing=$$(for p in $(APT_PACKAGES); do dpkg-query -W -f='$${Status}\n' $$p 2>/dev/null | grep -q 'install ok installed' || echo $$p; done); \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:" $$missing; \
	  apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends $$missing; \
	fi
	@touch $@
deps: $(STAMPS)/deps

$(STAMPS)/venv: requirements.txt $(STAMPS)/deps
	@mkdir -p $(STAMPS)
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.txt
	@touch $@
venv: $(STAMPS)/venv

# The C++ core, bindings, drivers, C++ tests and benchmarks in one CMake build (build/py),
# installed editable into .venv: Python edits take effect at once, C++ edits on `make build`.
build: $(STAMPS)/venv
	$(PY) -m pip install -q --no-build-isolation -e . \
	  -Cbuild-dir=$(BUILD) \
	  -Ccmake.define.PHOTOPOSE_BUILD_TESTS=ON \
	  -Ccmake.define.PHOTOPOSE_BUILD_BENCH=ON

# Every test runs in a network namespace with only loopback up: nothing a test does can
# reach beyond 127.0.0.0/8 (Aravis discovery broadcasts on every interface it sees).
ISOLATED := tools/isolated

test: build
	$(ISOLATED) $(MAKE) --no-print-directory test-cpp test-py

test-cpp:
	ctest --test-dir $(BUILD) --output-on-failure

test-py:
	$(PY) -m pytest -q -p no:cacheprovider

demo: build
	$(VENV)/bin/photopose demo

bench: build
	$(ISOLATED) bench/run_all

clean:
	rm -rf build
