# The two commands of the README's quick start. Both install what is missing first.
#   make train   a training run on the embedded simulator, default settings
#   make test    the whole test suite (what .ci/run calls)
PYTHON ?= python3
PYTEST_ARGS ?=

.PHONY: install train test

# torch first, pinned to the CPU build that lies on disk, so the project's own torch range installs
# nothing more.
install:
	$(PYTHON) -m pip install --quiet torch==2.13.0
	$(PYTHON) -m pip install --quiet -e '.[dev]'

train: install
	$(PYTHON) -m services.cli up

test: install
	$(PYTHON) -m pytest $(PYTEST_ARGS)
