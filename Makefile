# Street2GIS — the README's commands. Each does its own set-up first.
PY := .venv/bin/python
export QT_QPA_PLATFORM := offscreen

.PHONY: setup test demo bench train clean package fuzz

setup:
	@bash scripts/setup.sh

test: setup
	$(PY) -m pytest tests -q -ra --durations=15 -n $(or $(TEST_WORKERS),2) --dist loadfile

demo: setup
	$(PY) scripts/demo.py $(if $(OUT),--output $(OUT),)

bench: setup
	$(PY) scripts/bench.py

# Seeded mutation fuzzing of every reader (500 cases each; CASES=N to change).
fuzz: setup
	$(PY) scripts/fuzz.py --cases $(or $(CASES),500)

train: setup
	$(PY) scripts/train.py

clean:
	rm -rf .build demo out .pytest_cache

# The plugin ZIP for the QGIS plugin repository (.build/street2gis-<version>.zip).
package:
	python3 scripts/package.py $(if $(OUT),--output $(OUT),)
