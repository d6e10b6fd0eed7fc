# Two entry points for a fresh machine: `make demo` and `make test`.
# Everything they need is installed here (Debian packages when run as root, Python packages
# into .venv), so CI and a new machine behave like a developer's.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEBIAN_PACKAGES := libosmesa6 libgl1
export PYOPENGL_PLATFORM ?= osmesa

.PHONY: install system-deps test lint typecheck pytest demo bench clean

system-deps:
	@if ! ldconfig -p | grep -q libOSMesa; then \
	  if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null; then \
	    echo "installing Debian packages: $(DEBIAN_PACKAGES)"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(DEBIAN_PACKAGES) >/dev/null; \
	  else \
	    echo "warning: libOSMesa not found; install $(DEBIAN_PACKAGES) (rendering tests will skip)"; \
	  fi; \
	fi

$(STAMP): pyproject.toml
	$(MAKE) system-deps
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

lint: install
	$(BIN)/ruff check estimator app tests bench
	$(BIN)/ruff format --check estimator app tests bench

typecheck: install
	$(BIN)/mypy
	$(BIN)/mypy bench/run.py bench/oracle.py

pytest: install
	$(BIN)/pytest -q

test: lint typecheck pytest

demo: install
	$(BIN)/vfs demo

# The speed table (issue 4); not part of `make test`. Builds its assets once (a few minutes).
bench: install
	$(BIN)/python bench/run.py

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
