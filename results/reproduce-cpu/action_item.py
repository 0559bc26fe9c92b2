"""Run one Table V item of the cpu preset ahead of the job, under the job's own item key.

    uv run results/reproduce-cpu/action_item.py REPRESENTATION FRACTION [SEED]

The item (reproduce's action-prediction function with the preset's arguments) trains into
runs/reproduce-cpu/items/<key>, which the job then finds done; its result is printed and
written to runs/reproduce-cpu/ahead/<key>.json. A rerun resumes it.
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

from slots4robots.reproduce import stages
from slots4robots.reproduce.presets import cpu

RUN = Path("runs/reproduce-cpu")


def main(argv: list[str]) -> None:
    config = replace(cpu(), out=RUN)
    rows = (*config.action.representations, *config.action.references)
    if len(argv) not in (2, 3) or argv[0] not in rows:
        raise SystemExit(f"error: usage: action_item.py {{{','.join(rows)}}} FRACTION [SEED]")
    try:
        fraction, seed = float(argv[1]), int(argv[2]) if len(argv) == 3 else 0
    except ValueError:
        raise SystemExit(f"error: FRACTION and SEED must be numbers, got {argv[1:]}") from None
    if fraction not in config.action.fractions:
        raise SystemExit(f"error: FRACTION {fraction:g} is not one of the preset's "
                         f"{list(config.action.fractions)}")
    item = stages.action(stages.Context(config, RUN, None), argv[0], fraction, seed)
    result = item.run(RUN / "items" / item.key)
    (RUN / "ahead").mkdir(parents=True, exist_ok=True)
    (RUN / "ahead" / f"{item.key}.json").write_text(json.dumps(result, indent=1))
    print(json.dumps(result))


if __name__ == "__main__":
    main(sys.argv[1:])
