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

import json
import sys
from collections.abc import Sequence

import tyro

from slots4robots.cli import UNEXPECTED, run_tool
from slots4robots.reproduce import pipeline, presets
from slots4robots.reproduce.estimate import describe
from slots4robots.reproduce.presets import Config, as_dict


def parse(argv: Sequence[str]) -> Config:
    """The preset the command line names (its subcommand; smoke when none), with the command
    line's overrides."""
    defaults = {name: make() for name, make in presets.PRESETS.items()}
    descriptions = {name: " ".join((make.__doc__ or "").split()).split(": ")[0].split(". ")[0]
                    for name, make in presets.PRESETS.items()}  # its first clause
    choice = tyro.extras.subcommand_type_from_defaults(defaults, descriptions,
                                                       prefix_names=False)
    description = f"{__doc__.rstrip()}\n\nAdd --debug to see tracebacks."
    return tyro.cli(choice, default=defaults["smoke"], args=list(argv),
                    description=description)


def main(config: Config, echo=print) -> dict:
    presets.check(config)
    echo(json.dumps(as_dict(config), indent=1))
    if config.preset == "paper" and not config.yes:
        import torch

        if not torch.cuda.is_available():
            echo(describe(config))
            raise ValueError("the paper preset is meant for GPUs and this machine has no "
                             "CUDA; pass --yes to start it here anyway")
    return pipeline.run(config, echo)


def command(config: Config) -> None:
    """``main`` for the command line: a failed stage ends the job with status 1, after its
    report is written, so a script or CI that runs the job sees the failure."""
    results = main(config)
    failed = [name for name, s in results["stages"].items() if s["status"] == "failed"]
    if failed:
        print(f"error: stage{'s' * (len(failed) > 1)} {', '.join(failed)} failed (the reasons "
              f"are in {config.folder / 'report.md'} and the tracebacks in results.json); "
              f"the same command resumes after a fix", file=sys.stderr)
        sys.exit(UNEXPECTED)


if __name__ == "__main__":
    run_tool(command, Config, parse=parse)
