# Everything a fresh machine needs: `make demo` (the main job) and `make test` (the suite).
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup demo test lint clean-venv

$(STAMP): requirements.txt ros2_ws/src/tp_wam_bridge/setup.py ros2_ws/src/tp_policy_node/setup.py
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt
	$(PY) -m pip install --quiet -e ros2_ws/src/tp_wam_bridge -e ros2_ws/src/tp_policy_node
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	$(PY) tools/demo.py $(ARGS)

lint: $(STAMP)
	$(PY) -m ruff check .

test: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m pytest -n auto --dist loadgroup tests

clean-venv:
	rm -rf $(VENV)
