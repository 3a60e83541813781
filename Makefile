PY ?= python3
VENV := .venv
VPY := $(VENV)/bin/python

.PHONY: demo demo-time-of-day test build bench bench-tradeoff bench-shadowmaps clean

$(VPY): requirements.txt
	$(PY) -m venv $(VENV)
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install --quiet -r requirements.txt
	touch $(VPY)

demo: $(VPY)
	$(VPY) demo/level.py --out demo/out
	$(VPY) demo/modular.py --out demo/out

demo-time-of-day: $(VPY)
	$(VPY) demo/time_of_day.py

test: $(VPY)
	$(VPY) -m pytest tests -q

build: $(VPY)
	$(VPY) bin/build_extension.py --output dist

bench: $(VPY)
	$(VPY) bench/direct.py --scale 6 --subdivisions 2 --density 10

bench-tradeoff: $(VPY)
	$(VPY) -m pip install --quiet -r bench/requirements.txt
	$(VPY) bench/tradeoff.py --scenes cornell,window,level,level_380k --reference cornell=16384,window=4096,level=16384,level_380k=16384

bench-shadowmaps: $(VPY)
	$(VPY) bench/shadowmaps.py

clean:
	rm -rf dist wheels demo/out bench/out
