"""towerscan's bottom layer: what every other package uses, importing nothing of ours.

Atomic writes, the errors and the one exit-code table, robust statistics, YAML and JSON
document I/O, fan-out over processes or Ray tasks, thread shares, logging, the workspace's
file names and the stage names.
"""

__version__ = "0.1.0"
