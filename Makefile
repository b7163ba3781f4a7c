# Two commands set everything up on a fresh machine: `make demo` and `make test`.
# One reproduces every committed study (sweeps/studies.toml): `make reproduce`, resumable;
# `make reproduce-plan` prints its steps and expected time first, `make reproduce-check`
# reruns two seeds of each study against the committed per-seed rows.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
INSTALL_LOG := $(VENV)/install.log

.PHONY: demo test test-integration lint clean reproduce reproduce-check reproduce-plan

# Reinstall when pyproject.toml is newer than the last install. The installer's output
# goes to $(INSTALL_LOG); on failure its last lines are shown.
$(STAMP): pyproject.toml
	@echo "setting up $(VENV) (pip's output: $(INSTALL_LOG))"
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@( $(BIN)/python -m pip install --upgrade pip && \
	   $(BIN)/python -m pip install -e '.[dev]' ) > $(INSTALL_LOG) 2>&1 \
	   || { tail -n 30 $(INSTALL_LOG); echo "install failed: see $(INSTALL_LOG)"; exit 1; }
	@touch $(STAMP)

# CI's second tier also checks the bootstrap against rliable's (tests/test_ci_method.py):
# the test-only extra, installed on top of the first.
STATS_STAMP := $(VENV)/.installed-stats-check
$(STATS_STAMP): $(STAMP)
	@( $(BIN)/python -m pip install -e '.[dev,stats-check]' ) >> $(INSTALL_LOG) 2>&1 \
	   || { tail -n 30 $(INSTALL_LOG); echo "install failed: see $(INSTALL_LOG)"; exit 1; }
	@touch $(STATS_STAMP)

demo: $(STAMP)
	@$(BIN)/mjx-reach demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

# The heavier checks (pytest's integration marker): each is of modules `make test` already
# exercises on smaller cases, with programs of its own to compile, and the bootstrap
# against rliable's. CI runs them after `make test`.
test-integration: $(STATS_STAMP)
	MJX_REACH_REQUIRE_RLIABLE=1 $(BIN)/python -m pytest -q -m integration

reproduce: $(STAMP)
	$(BIN)/python -m mjx_reach.reproduce run

reproduce-check: $(STAMP)
	$(BIN)/python -m mjx_reach.reproduce check --jobs 2

reproduce-plan: $(STAMP)
	$(BIN)/python -m mjx_reach.reproduce plan

lint: $(STAMP)
	$(BIN)/ruff check mjx_reach tests notebooks
	$(BIN)/ruff format --check mjx_reach tests notebooks
	$(BIN)/lint-imports

clean:
	rm -rf $(VENV) build *.egg-info
