# cellctl — two commands: `make demo` and `make test`. Both set up what they need.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
APT_PACKAGES := default-jre-headless graphviz default-jdk-headless default-jre xvfb imagemagick

.PHONY: demo test venv system-deps lcmtypes check-lcmtypes lint spy diagram bench clean

demo: $(STAMP)
	$(VENV)/bin/cellctl demo

test: $(STAMP)
	$(PY) tools/lcmgen.py --check
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q

venv: $(STAMP)

# Debian packages: a Java runtime for the LCM TCP hub and lcm-spy, Graphviz for the FSM diagram,
# a JDK (javac, jar) for lcm-spy's message jar, a full JRE (AWT) for the lcm-spy window, Xvfb and ImageMagick for its screenshot test.
system-deps:
	@missing=""; \
	command -v java >/dev/null || missing="$$missing default-jre-headless"; \
	command -v dot >/dev/null || missing="$$missing graphviz"; \
	command -v javac >/dev/null || missing="$$missing default-jdk-headless"; \
	ls /usr/lib/jvm/*/lib/libawt_xawt.so >/dev/null 2>&1 || missing="$$missing default-jre"; \
	command -v Xvfb >/dev/null || missing="$$missing xvfb"; \
	command -v import >/dev/null || missing="$$missing imagemagick"; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi

$(STAMP): setup.cfg pyproject.toml | system-deps
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

lcmtypes: $(STAMP)
	$(PY) tools/lcmgen.py

check-lcmtypes: $(STAMP)
	$(PY) tools/lcmgen.py --check

lint: $(STAMP)
	$(VENV)/bin/ruff check .

spy: $(STAMP)
	$(VENV)/bin/cellctl spy

diagram: $(STAMP)
	$(VENV)/bin/cellctl diagram --out docs/fsm

bench: $(STAMP)
	$(VENV)/bin/cellctl bench sim
	$(VENV)/bin/cellctl bench planner
	$(VENV)/bin/cellctl bench train
	$(VENV)/bin/cellctl bench collect

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
