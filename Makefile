# uam_impedance: make demo | test | study | bench | install | clean | distclean
#
# Everything runs from a venv ($(VENV), made here with python3.11 or python3),
# into which the package is pip-installed non-editable with its test extras,
# exactly as a user would (`pip install '.[test]'`). After that first full
# install, every `make test` only reinstalls the package itself (--no-deps,
# a few seconds) so that the installed copy matches the tree; the full install
# runs again when setup.py changes (a stamp file in the venv).

VENV ?= .venv
PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3)
PYTEST_ARGS ?=
DEMO_ARGS ?=
STUDY_ARGS ?=

VPY := $(VENV)/bin/python
VENV_ABS := $(abspath $(VENV))
DEPS_STAMP := $(VENV)/.uam-deps-installed

# ROS environment of test, demo and bench. Discovery stays on this machine:
# override only on the command line (`make demo DISCOVERY_RANGE=SUBNET`), not
# from the shell environment. The domain id is random-ish per make run (tests
# pick their own in test/conftest.py); a ROS_DOMAIN_ID in the environment wins.
DISCOVERY_RANGE := LOCALHOST
ROS_DOMAIN_ID ?= $(shell expr $$$$ % 100 + 1)
UAM_AMENT_PREFIX_PATH := $(VENV_ABS)$(if $(AMENT_PREFIX_PATH),:$(AMENT_PREFIX_PATH))

test demo bench: export ROS_AUTOMATIC_DISCOVERY_RANGE := $(DISCOVERY_RANGE)
test demo bench: export ROS_DOMAIN_ID := $(ROS_DOMAIN_ID)
test demo bench: export AMENT_PREFIX_PATH := $(UAM_AMENT_PREFIX_PATH)
test demo bench: export PATH := $(VENV_ABS)/bin:$(PATH)
# A static peer would be contacted whatever the range; ROS_LOCALHOST_ONLY is
# deprecated in Jazzy and overrides the range.
unexport ROS_STATIC_PEERS ROS_LOCALHOST_ONLY

.PHONY: all venv install test demo study bench clean distclean

all: test

$(VPY):
	@test -n "$(PYTHON)" || { echo "make: need python3.11 or python3 on PATH" >&2; exit 1; }
	$(PYTHON) -m venv $(VENV)

# wheel: lets `install` below build with the venv's own setuptools (no build
# isolation, no index: about 2 s instead of 7 s).
# COLCON_IGNORE: colcon must not crawl the venv when the repo sits in a colcon
# workspace (the ROS wheels put 71 share/*/package.xml files in it; colcon
# skips a hidden .venv anyway, but not VENV=venv).
$(DEPS_STAMP): setup.py | $(VPY)
	$(VPY) -m pip install --disable-pip-version-check wheel '.[test]'
	touch $(VENV)/COLCON_IGNORE $@

venv: $(DEPS_STAMP)

# After the package: compile every numba kernel into its on-disk cache (uam_sim/warmup.py;
# seconds the first time, well under one once cached), so that nodes and tests start warm.
install: $(DEPS_STAMP)
	$(VPY) -m pip install --disable-pip-version-check --quiet --no-index --no-deps \
	    --no-build-isolation --force-reinstall .
	cd $(VENV) && ./bin/python -m uam_sim.warmup

test: install
	$(VENV)/bin/pytest $(PYTEST_ARGS)

demo: install
	$(VENV)/bin/uam-case --out results/demo $(DEMO_ARGS)
	$(VENV)/bin/uam-case --engine uam --case case2 --controller fontsm_dob --out results/demo/aircraft $(DEMO_ARGS)

# Every published result from scratch (in-process, no ROS; a LocalCluster of one worker per
# core, or STUDY_ARGS='--scheduler tcp://HOST:PORT'; each step resumes from its cache in
# results/): the fair tuning (config/study_tune.yaml -> docs/study_tune.md, and its profile
# copied to config/profile_fair.yaml), the published study (config/study_paper.yaml ->
# docs/study.md), the same on the fair-tuned profile (-> docs/study_fair.md), the headline of
# docs/results.md, and the benchmark's leaderboard (config/bench_robustness.yaml ->
# docs/leaderboard.md), and the coupled family (config/study_coupled.yaml -> docs/study_coupled.md).
# About 25 minutes on 2 cores (tuning 8, studies 3 each, coupled about 6, leaderboard 7).
study: install
	$(VENV)/bin/uam-study config/study_tune.yaml --out results/tune --doc docs/study_tune.md $(STUDY_ARGS)
	{ echo '# Fair-tuned gain profile (--profile fair), written by uam-study config/study_tune.yaml (uam_sim/study/tune.py);'; \
	  echo '# regenerate with make study (or uam-study config/study_tune.yaml --out results/tune and copy results/tune/profile_tuned.yaml here).'; \
	  echo '# Not the default (config/profile_tuned.yaml is): docs/decisions.md sections 19 and 33 say why and what it changes.'; \
	  cat results/tune/profile_tuned.yaml; } > config/profile_fair.yaml
	$(VENV)/bin/uam-study config/study_paper.yaml --out results/study --doc docs/study.md $(STUDY_ARGS)
	$(VENV)/bin/uam-study config/study_paper_fair.yaml --out results/study_fair --doc docs/study_fair.md $(STUDY_ARGS)
	$(VENV)/bin/python -m uam_sim.study.headline docs/results.md
	$(VENV)/bin/uam-study config/study_coupled.yaml --out results/coupled --doc docs/study_coupled.md $(STUDY_ARGS)
	$(VENV)/bin/uam-bench config/bench_robustness.yaml --out results/bench_board --doc docs/leaderboard.md $(STUDY_ARGS)

# The benchmarks (docs/benchmarks.md), then the report built from their JSON
# (results/bench/). Not bench/tune_gains.py: that is the gain search (about 12
# minutes, and it rewrites config/profile_tuned.yaml). The profilers are dev
# tools, installed into the venv here only (not in setup.py: `make test` and
# the package do not need them).
BENCH_SCRIPTS := bench/bench_simulate.py bench/bench_core_stack.py bench/bench_fractional.py \
                 bench/bench_stack.py bench/profile_hot.py
BENCH_TOOLS_STAMP := $(VENV)/.uam-bench-tools-installed

$(BENCH_TOOLS_STAMP): | $(VPY)
	$(VPY) -m pip install --disable-pip-version-check pyinstrument py-spy
	touch $@

bench: install $(BENCH_TOOLS_STAMP)
	@status=0; for f in $(BENCH_SCRIPTS); do \
	    echo "== $$f"; $(VPY) "$$f" || { echo "bench: $$f failed" >&2; status=1; }; \
	done; echo "== bench/report.py"; $(VPY) bench/report.py && exit $$status

clean:
	rm -rf build install log .pytest_cache .hypothesis *.egg-info
	find . -path ./$(VENV) -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV) results
