# The two commands of the README's quick start. Both first install what is missing into a virtual
# environment of the checkout's own (.venv), so a system Python that refuses pip (externally managed,
# PEP 668) is no obstacle and nothing is installed into it.
#   make train   a training run on the embedded simulator, default settings
#   make test    the whole test suite (what .ci/run calls)
# `. .venv/bin/activate` puts the `planrl` command of the README on PATH.
PYTHON ?= python3
VENV ?= .venv
PYTEST_ARGS ?=
VENV_PYTHON := $(VENV)/bin/python

.PHONY: install train test

# --system-site-packages: what the machine already has (torch, SUMO: over a gigabyte) is used, not
# downloaded again; what is missing or of a version the project does not take goes into the venv.
$(VENV_PYTHON):
	$(PYTHON) -m venv --system-site-packages $(VENV)

# torch first, pinned to the CPU build that lies on disk, so the project's own torch range installs
# nothing more. The stamp file makes a rerun skip pip until pyproject.toml changes.
$(VENV)/.installed: pyproject.toml | $(VENV_PYTHON)
	$(VENV_PYTHON) -m pip install --quiet torch==2.13.0
	$(VENV_PYTHON) -m pip install --quiet -e '.[dev]'
	touch $@

install: $(VENV)/.installed

train: install
	$(VENV_PYTHON) -m services.cli up

test: install
	$(VENV_PYTHON) -m pytest $(PYTEST_ARGS)
