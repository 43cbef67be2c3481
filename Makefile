# make demo · make test · make bench: each creates .venv (python3 -m venv) when missing
# and installs the project into it (editable), then runs.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
OUT    ?= out

.PHONY: demo test bench lint clean venv

# The project's own modules compiled to bytecode, as pip does for what it installs (an
# editable install is not): where PYTHONDONTWRITEBYTECODE is set, every `smc` would
# otherwise compile them anew (about 0.1-0.2 s of `smc sim`'s start-up, issue 17).
# A stale file is only recompiled in memory, never run.
BYTECODE = $(PY) -m compileall -q shared services

venv: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	$(BYTECODE)
	@touch $(STAMP)

# A real mission: router and every service as its own process over Zenoh, 600 s of
# mission time sped up 12x (about a minute).
demo: $(STAMP)
	$(VENV)/bin/smc run bimodal --vehicles 2 --speed 12 --out $(OUT)/demo --force
	@echo "Figures: $(OUT)/demo/trajectory.png, metric.png and tracking.png;" \
	      "log: $(OUT)/demo/mission.mcap (Foxglove); process logs: $(OUT)/demo/logs/"

# The layering contracts first (pyproject.toml, [tool.importlinter]): a layering break fails
# the run before any test does.
test: $(STAMP)
	$(VENV)/bin/lint-imports --no-logo
	$(PY) -m pytest -q

bench: $(STAMP)
	$(BYTECODE)
	$(PY) -m smc.app.benchmarks

lint: $(STAMP)
	$(VENV)/bin/ruff check shared services tests
	$(VENV)/bin/lint-imports --no-logo

clean:
	rm -rf $(VENV) $(OUT) build *.egg-info
