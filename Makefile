# Development entry points. Everything runs from a private virtualenv (.venv)
# built from the pinned requirement files; ROS 2 Jazzy comes from PyPI wheels
# (cp311 only, so python3 must be Python 3.11).

PYTHON ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.stamp
# The installer itself is pinned too, so that the editable install below is
# built by a known setuptools (with --no-build-isolation) on every machine.
BOOTSTRAP := pip==23.2.1 setuptools==65.5.0 wheel==0.45.1
PYTEST := $(VPY) -m pytest -p no:cacheprovider

.PHONY: venv test lint demo bench soak stability-map clean

venv: $(STAMP)

# --use-pep517 makes the editable install a PEP 660 one: pip then writes the
# console scripts to .venv/bin. Without it pip 23.2 falls back to a legacy
# "setup.py develop", which honours setup.cfg's [develop] script_dir and puts
# them in .venv/lib/orientation_controller instead.
$(STAMP): setup.py setup.cfg package.xml requirements.txt requirements-dev.txt
	@$(PYTHON) -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11) and "ROS 2 Jazzy wheels need Python 3.11, $(PYTHON) is " + sys.version.split()[0])'
	@$(VPY) -m pip --version >/dev/null 2>&1 || { rm -rf $(VENV) && $(PYTHON) -m venv $(VENV); }
	$(VPY) -m pip install -q $(BOOTSTRAP)
	$(VPY) -m pip install -q -r requirements.txt -r requirements-dev.txt
	$(VPY) -m pip install -q --no-build-isolation --use-pep517 -e .
	touch $@

test: venv
	$(PYTEST) test/ -q --durations=10

lint: venv
	$(PYTEST) test/test_flake8.py test/test_pep257.py -q

demo: venv
	$(VPY) -m orientation_controller.demo

bench: venv
	$(VPY) benchmarks/run.py

soak: venv
	$(VPY) benchmarks/soak.py

# doc/stability_map.png, from lockstep runs of the nodes (about 5 s).
stability-map: venv
	$(VPY) doc/stability_map.py

clean:
	rm -rf $(VENV) build install log .pytest_cache .hypothesis *.egg-info demo.png
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
