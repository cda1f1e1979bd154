# fivebar_ros developer entry points. Every recipe runs in one bash with scripts/env.sh sourced.
#   make setup   venv + ROS 2 (PyPI wheels, or /opt/ros/jazzy) + colcon build; quick when unchanged
#   make test    setup, then ruff, mypy, pytest test/, and the ROS-free `pip install .` check
#   make demo    setup, then the offline reproduction of the paper's figures into out/
#   make bench   setup, then the benchmark script
#   make clean   remove build products (keeps .venv; `make distclean` removes it too)
SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.ONESHELL:
.DEFAULT_GOAL := test

ENV := source scripts/env.sh
OUT ?= out

.PHONY: setup test lint typecheck pytest check-pip demo bench clean distclean

setup:
	bash scripts/setup.sh

lint: setup
	$(ENV)
	ruff check fivebar_ros test scripts

# mypy covers all of fivebar_ros/ (the ROS side too; only the generated msg/ is excluded in setup.cfg).
typecheck: setup
	$(ENV)
	mypy fivebar_ros

pytest: setup
	$(ENV)
	pytest test/ -q

check-pip: setup
	bash scripts/check_pip_install.sh

test: setup lint typecheck pytest check-pip

demo: setup
	$(ENV)
	python -m fivebar_ros.cli.demo --out $(OUT)/

bench: setup
	$(ENV)
	python -m fivebar_ros.bench

clean:
	rm -rf build install log $(OUT) .mypy_cache .ruff_cache .pytest_cache *.egg-info
	find fivebar_ros test scripts -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf .venv
