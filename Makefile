# afsmc_pendulum: `make demo` runs the main job, `make test` the whole suite. Both set up first.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
INSTALL := install
# ROS processes never talk beyond this machine; every run picks its own domain unless told.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export AMENT_PREFIX_PATH := $(CURDIR)/$(INSTALL)/afsmc_pendulum:$(CURDIR)/$(VENV)
export PYTHONPATH := $(CURDIR)$(if $(PYTHONPATH),:$(PYTHONPATH))
export MPLBACKEND ?= Agg

.PHONY: setup build demo test test-core bench lint clean

setup: $(STAMP) build

$(STAMP): requirements.txt
	test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --quiet -r requirements.txt
	touch $(VENV)/COLCON_IGNORE $@

# colcon builds the ament_python package into install/ (what `ros2 run` looks up).
build: $(STAMP)
	mkdir -p build && touch build/COLCON_IGNORE
	source $(VENV)/bin/activate && colcon --log-base build/colcon-log build \
		--base-paths . --build-base build --install-base $(INSTALL) \
		--packages-select afsmc_pendulum --event-handlers console_cohesion- > build/colcon.out 2>&1 \
		|| { cat build/colcon.out; exit 1; }

# The whole graph (plant, controller, reference as separate processes) in lockstep on the
# default scenario, recorded to runs/demo/run.mcap, then the report drawn from that bag alone.
DEMO_OUT := runs/demo
EXE := install/afsmc_pendulum/lib/afsmc_pendulum
demo: setup
	rm -rf $(DEMO_OUT)
	source install/setup.bash && export ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-$$(( 140 + $$$$ % 80 ))} && \
		$(EXE)/bringup --scenario generic_orbit --mode lockstep --out $(DEMO_OUT) && \
		$(EXE)/report $(DEMO_OUT)/run.mcap --out $(DEMO_OUT)/report && \
		$(EXE)/replay $(DEMO_OUT)/run.mcap

test: setup
	$(VPY) -m pytest -q test

# the ROS-free layer alone: the tests not marked `ros`, with every ROS import refused (no
# colcon build needed: scenarios come from the source tree, .msg files from the venv's share/)
test-core: $(STAMP)
	AFSMC_TEST_CORE=1 $(VPY) -m pytest -q -m "not ros" test

bench: setup
	$(VPY) bench/core.py
	$(VPY) bench/offline.py
	$(VPY) bench/codec.py
	$(VPY) bench/graph.py

lint: setup
	$(VENV)/bin/ruff check .

clean:
	rm -rf build $(INSTALL) log runs
