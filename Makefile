# relacc: two commands.  `make demo` runs the main job on the built-in default data,
# `make test` runs the whole test suite.  Both do their own set-up (venv + colcon build).
SHELL := /bin/bash
.SHELLFLAGS := -eo pipefail -c
PYTHON ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
VENV_STAMP := $(VENV)/.requirements-installed
BUILD_STAMP := install/.relacc-built
PKG_FILES := $(shell find src -name package.xml -o -name setup.py -o -name setup.cfg -o -path '*/resource/*' -type f -o -path '*/config/*.yaml' 2>/dev/null) colcon.meta
# everything that runs in the workspace environment goes through this
ENV := scripts/ws-env

.PHONY: setup build test demo clean bench

setup: $(VENV_STAMP) $(BUILD_STAMP)

$(VENV_STAMP): requirements.txt scripts/build_tf2_msgs.py
	@echo "[setup] creating $(VENV) from requirements.txt (pinned)"
	@test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	@$(VPY) -m pip install -q --disable-pip-version-check -r requirements.txt 2>&1 | grep -v 'is ignored' || true
	@# tf2_msgs (/tf_static) has no wheel: generated and compiled from its one-line definition
	@$(VPY) scripts/build_tf2_msgs.py
	@$(VPY) -c "import rclpy, rosbags, mcap, allantools, numpy, scipy, matplotlib, tf2_msgs.msg, dask.distributed, pyarrow.parquet, tqdm" || { echo "[setup] dependency import failed"; exit 1; }
	@touch $@

# symlink-install: the install tree points into src/, so code edits need no rebuild;
# only package metadata changes (entry points, data files) trigger colcon build again.
$(BUILD_STAMP): $(VENV_STAMP) $(PKG_FILES)
	@echo "[setup] colcon build"
	@. $(VENV)/bin/activate && colcon --log-base log build --symlink-install --base-paths src \
	    --event-handlers console_cohesion- summary- status- 2>&1 | tail -n 3
	@$(ENV) python scripts/warm_caches.py
	@touch $@

build: $(BUILD_STAMP)

test: setup
	@$(ENV) python -m pytest -q -p no:cacheprovider --import-mode=importlib \
	    src/gnss_ins_ekf/test src/graft_imu/test src/relacc_analyzer/test tests $(PYTEST_ARGS)

demo: setup
	@$(ENV) python scripts/demo.py

bench: setup
	@for b in bench/bench_*.py; do echo "== $$b"; $(ENV) python $$b; done

clean:
	rm -rf build install log
