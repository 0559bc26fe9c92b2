"""The main job (tools/reproduce.py): its command line parsed onto a preset, the paper preset's
question on a machine without CUDA, the pipeline run and its exit status."""
from __future__ import annotations

import json
import sys
from collections.abc import Sequence

import tyro

from slots4robots.cli import UNEXPECTED
from slots4robots.reproduce import pipeline, presets
from slots4robots.reproduce.estimate import describe
from slots4robots.reproduce.presets import Config, as_dict


def parse(argv: Sequence[str], description: str | None = None) -> Config:
    """The preset the command line names (its subcommand; smoke when none), with the command
    line's overrides; ``description`` heads the help (tools/reproduce.py's)."""
    defaults = {name: make() for name, make in presets.PRESETS.items()}
    descriptions = {name: " ".join((make.__doc__ or "").split()).split(": ")[0].split(". ")[0]
                    for name, make in presets.PRESETS.items()}  # its first clause
    choice = tyro.extras.subcommand_type_from_defaults(defaults, descriptions,
                                                       prefix_names=False)
    description = f"{(description or __doc__).rstrip()}\n\nAdd --debug to see tracebacks."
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

