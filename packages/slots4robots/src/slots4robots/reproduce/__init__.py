"""The glue behind tools/reproduce.py, one job a module.

presets  the stage configs (one dataclass a stage) and the four presets
cache    content-addressed items (one tool run each) and stage records, both with done markers
executor the sweep of independent items: in order here, in worker processes, or as Ray tasks
runners  what one item does: a call of an existing tool's main (collect, train, evaluate)
action   the action-prediction item (an MSE policy scored on held-out episodes' steps)
stages   the six stages: which items each needs and what it keeps of their results
figures  the matplotlib figures of the report
report   report.md, a self-contained report.html and results.json
estimate the rough cost of a preset on a CPU (asked before the paper preset runs there)
"""
