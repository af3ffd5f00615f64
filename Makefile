# Set-up and run. Every target creates .venv and installs what it needs from the package registries.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip install --quiet --disable-pip-version-check
OUT    ?= out/demo

.PHONY: demo test bench view clean

$(VENV)/.base: pyproject.toml package.json package-lock.json
	$(PYTHON) -m venv $(VENV)
	$(PIP) --upgrade pip
	$(PIP) -e .
	npm ci --no-audit --no-fund --loglevel=error   # three.js for the viewer, from the npm registry
	touch $@

# The browser tests drive Debian's Chromium (installed with apt as root; never a downloaded browser).
$(VENV)/.test: $(VENV)/.base
	$(PIP) -e '.[test,eval]'
	command -v chromium >/dev/null || (apt-get update -qq && apt-get install -y -qq chromium)
	touch $@

demo: $(VENV)/.base
	$(VENV)/bin/mrhmm demo $(OUT)

test: $(VENV)/.test
	$(PY) -m pytest

bench: $(VENV)/.test
	$(PY) benchmarks/run.py

view: $(VENV)/.base
	test -f $(OUT)/model.npz || $(VENV)/bin/mrhmm demo $(OUT)
	$(VENV)/bin/mrhmm view $(OUT)/model.npz

clean:
	rm -rf $(VENV) out
