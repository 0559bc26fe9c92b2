"""The main job: the paper's pipeline end to end at a preset scale, ending in a report.

    uv run tools/reproduce.py                          # smoke: toy scale, minutes on a CPU
    uv run tools/reproduce.py test                     # seconds a stage (the tests use it)
    uv run tools/reproduce.py cpu --out runs/reproduce-cpu     # hours; resumable
    uv run tools/reproduce.py paper --yes              # the paper's settings (GPUs)
    uv run tools/reproduce.py smoke --policy.demos 10 20 --stages policy
    uv run tools/reproduce.py cpu --help               # every setting of a preset

Stages: (1) collect oracle demonstrations of BlockPush1/4/8; (2) train Slot Attention,
autoencoder and MoCo encoders; (3) localization, PCK@0.1 (paper Tables I-III) and PCK against
the number of blocks; (4) IBC for each representation x demonstrations x training seed,
evaluated on held-out configurations (Table IV); (5) action prediction from one frame and
the target (Table V); (6) IBC success against the number of slots. The preset, a subcommand
(smoke when none is named; printed at start, saved as OUT/preset.json), holds one config a
stage; any field can be set after it on the command line. Every tool run is an item cached
in OUT/items by a hash of its settings and of its inputs; a stage is skipped when its record
in OUT/stages matches, so a killed job resumes with the same command and a changed setting
recomputes the stages it affects. The report: OUT/report.md, a self-contained
OUT/report.html and every number in OUT/results.json.
"""

from __future__ import annotations

from slots4robots.cli import run_tool
from slots4robots.jobs.reproduce import command, parse
from slots4robots.reproduce.presets import Config

if __name__ == "__main__":
    run_tool(command, Config, parse=lambda argv: parse(argv, __doc__))
