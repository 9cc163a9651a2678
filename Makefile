SHELL := /bin/bash
.PHONY: setup test demo experiment calibration band bench lint clean

setup:  ## create .venv, install pinned deps, build ros2_ws (fast when nothing changed)
	scripts/setup.sh

test:  ## set up when needed, then run all tests
	scripts/test.sh $(ARGS)

demo:  ## set up when needed, then run the main job
	scripts/demo.sh $(ARGS)

OUT ?= docs/results
experiment:  ## Table I (rows x 2 objects x 50 trials, evaluation seeds, all cores) into $(OUT); into docs/results also README's table
	scripts/setup.sh && source scripts/env.sh && python -m tic_experiment.experiment --backend inprocess --out $(OUT) \
		$(if $(filter docs/results,$(OUT)),--update-readme README.md) $(ARGS)

calibration:  ## the slip calibration (paper sec. IV-C, Fig. 4) of both objects into src/tic_objects/config; rerun after a physics change
	scripts/setup.sh && source scripts/env.sh && python -m tic_experiment.slip_calibration --out-dir src/tic_objects/config \
		--plot-dir docs/figures $(ARGS)

BAND_OUT ?= results/band
band:  ## sensitivity band: the paper's rows x 2 objects x low/centre/high of each decisive constant x 20 trials into $(BAND_OUT)
	scripts/setup.sh && source scripts/env.sh && python -m tic_experiment.band --out $(BAND_OUT) $(ARGS)

bench:  ## set up when needed, then run the benchmarks in bench/
	scripts/setup.sh && source scripts/env.sh && python bench/run_all.py $(ARGS)

lint:
	scripts/setup.sh && .venv/bin/ruff check .

clean:
	rm -rf ros2_ws/build ros2_ws/install ros2_ws/log
