"""The command line: ``robonet run|resume|report|compare|export|render|train-design|play``.

:mod:`~robonet.cli.commands` parses and dispatches; the other modules are the commands that need
more than a few lines (reports, the method table and figure, filming, training one design).
"""

from robonet.cli.commands import main

__all__ = ["main"]
