"""The jobs behind the tools that the pipeline runs, as library functions: each module
holds a tool's ``Args`` and ``main`` (tools/<name>.py is its command line)."""
