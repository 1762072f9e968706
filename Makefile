# Single entry point. Every target sets up what it needs and skips what is already done.
VENV      ?= .venv
PYTHON    ?= python3
PY        := $(VENV)/bin/python
PIP       := $(PY) -m pip --disable-pip-version-check -q
export MUJOCO_GL ?= egl
SOURCES   := $(shell find cpp python -type f \( -name '*.cpp' -o -name '*.hpp' -o -name '*.py' -o -name '*.pyi' -o -name '*.typed' \) 2>/dev/null) CMakeLists.txt pyproject.toml

.PHONY: demo test bench lint format dev devtest mutate clean sysdeps

$(VENV)/.sysdeps: .ci/sysdeps.sh
	@mkdir -p $(VENV)
	./.ci/sysdeps.sh
	@touch $@

$(PY):
	$(PYTHON) -m venv $(VENV)

$(VENV)/.deps: $(PY) constraints.txt pyproject.toml
	$(PIP) install --upgrade "pip>=24"
	$(PIP) install -c constraints.txt scikit-build-core pybind11 cmeel-eigen \
	  numpy pyyaml pydantic mujoco opencv-python-headless pupil-apriltags matplotlib tqdm \
	  pytest hypothesis scipy osqp casadi jsonschema ruff ray foxglove-sdk mcap gymnasium viser
	@touch $@

# Non-isolated, incremental (scikit-build-core keeps build/<wheel tag>).
$(VENV)/.installed: $(VENV)/.sysdeps $(VENV)/.deps $(SOURCES)
	$(PIP) install --no-build-isolation --no-deps -c constraints.txt ".[test,ray,mcap,gym,ui]"
	@touch $@

demo: $(VENV)/.installed
	$(VENV)/bin/pcnmpc demo

test: $(VENV)/.installed
	cd tests && ../$(PY) -m pytest -c ../pyproject.toml --rootdir=.. $(PYTEST_ARGS)

bench: $(VENV)/.installed
	$(VENV)/bin/pcnmpc bench --json

CXX_SOURCES := $(wildcard cpp/src/*.cpp cpp/include/pcnmpc/*.hpp cpp/bindings/*.cpp cpp/bindings/*.hpp)

lint: $(VENV)/.deps
	$(VENV)/bin/ruff check python tests examples tools
	$(VENV)/bin/ruff format --check python tests examples tools
	@if command -v clang-format >/dev/null; then clang-format --dry-run -Werror $(CXX_SOURCES); \
	else echo "clang-format not found: C++ style not checked"; fi

format: $(VENV)/.deps
	$(VENV)/bin/ruff format python tests examples tools
	$(VENV)/bin/ruff check --fix python tests examples tools
	@if command -v clang-format >/dev/null; then clang-format -i $(CXX_SOURCES); fi

# Developer loop: in-tree build of the extension into python/pcnmpc, tests from the source tree.
dev: $(VENV)/.deps
	cmake -S . -B build/dev -DCMAKE_BUILD_TYPE=Release -DPython_EXECUTABLE=$(abspath $(PY)) \
	  -Dpybind11_DIR=$$($(PY) -m pybind11 --cmakedir) > /dev/null
	cmake --build build/dev -j2
	cp build/dev/_core*.so python/pcnmpc/

devtest: dev
	PYTHONPATH=$(abspath python) $(PY) -m pytest $(PYTEST_ARGS)

# Mutation check (issue 20), NOT part of `make test`: each mutant of tools/mutants.toml is planted,
# built (C++: incremental, build/mutate), tested with its targeted tests and reverted; reports the
# survivors and the survival rate (also build/mutate/report.json). Needs a clean tree.
# MUTATE_ARGS="--only reset,weights" or "--suite-rev main" (the tests of another revision).
mutate: $(VENV)/.deps
	$(PY) tools/mutate.py $(MUTATE_ARGS)

clean:
	rm -rf build python/pcnmpc/_core*.so
