# Two entry points for a fresh machine: `make demo` and `make test`.
# Everything they need is installed here (Debian packages when run as root, Python packages
# into .venv), so CI and a new machine behave like a developer's.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# libosmesa6 + libgl1: off-screen rendering; chromium: the dashboard's browser tests.
DEBIAN_PACKAGES := libosmesa6 libgl1 chromium
export PYOPENGL_PLATFORM ?= osmesa

.PHONY: install system-deps js-deps test lint typecheck pytest demo bench bench-stream bench-live bench-cluster drill-two-hosts bench-console bench-first-frame clean

system-deps:
	@if ! ldconfig -p | grep -q libOSMesa || ! command -v chromium >/dev/null; then \
	  if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null; then \
	    echo "installing Debian packages: $(DEBIAN_PACKAGES)"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(DEBIAN_PACKAGES) >/dev/null; \
	  else \
	    echo "warning: install $(DEBIAN_PACKAGES) (rendering and browser tests will skip)"; \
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
	$(BIN)/mypy bench/run.py bench/oracle.py bench/pose_stream.py bench/live.py bench/calibration.py bench/diagnose.py bench/video.py bench/depth_errors.py bench/crossfades.py bench/console_load.py bench/compare_estimates.py bench/first_frame.py bench/worst_frames.py bench/cluster.py bench/two_hosts.py bench/checkouts.py bench/failure_overlap.py bench/show_stalls.py

# The glTF tests' JavaScript (Khronos validator, three.js), pinned in tests/js/package.json;
# without node and npm those tests skip and say why.
js-deps:
	@if command -v npm >/dev/null; then \
	  cd tests/js && npm install --no-audit --no-fund --silent; \
	else \
	  echo "warning: npm not found: the glTF validator and three.js tests will skip"; \
	fi

pytest: install js-deps
	$(BIN)/pytest -q

test: lint typecheck pytest

demo: install
	$(BIN)/vfs demo

# The speed table (issue 4); not part of `make test`. Builds its assets once (a few minutes).
bench: install
	$(BIN)/python bench/run.py

# The pose stream's figures (issue 5): 20 websocket clients at 100 Hz, and the demo show's latency.
bench-stream: install
	$(BIN)/python bench/pose_stream.py

# The live show's figures (issue 26): 2 and 4 cameras x paper and best x two dictionary sizes,
# each beside the same show run one update after the other; prepares the demo stages once.
bench-live: install
	$(BIN)/python bench/live.py

# The show spread over machines (issue 32): Ray's hops, the payload per camera-frame, frame
# sets per second with 2, 4 and 6 cameras beside the single-process console, and how many
# machines six cameras at 100 fps need; renders the whole-runway footage once (minutes).
bench-cluster: install
	$(BIN)/python bench/cluster.py

# docs/cluster.md's two machines on this host (root: a network namespace is machine B).
drill-two-hosts: install
	bench/two_hosts.sh

# The console under load (issue 27): a 520 s show's exports, GET /api/shows at 100 requests/s
# during the demo show, beside its frame rate; --checkout PATH measures another commit.
bench-console: install
	$(BIN)/python bench/console_load.py

# Time from Start to the first estimated frame, cold (empty numba cache) and warm.
bench-first-frame: install
	$(BIN)/python bench/first_frame.py

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
