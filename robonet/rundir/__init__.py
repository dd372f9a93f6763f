"""A run directory's infrastructure: the lock and resume checks, the input checks every command shares,
the progress line, and readers of what a run wrote.

The components (:mod:`robonet.envs`, :mod:`robonet.gflownet`, :mod:`robonet.evaluation`,
:mod:`robonet.rewards`) know nothing of run directories; the experiments and the command line use
this package to own one.
"""

from robonet.rundir.lock import RunClaim, RunDirectory, RunDirectoryBusy, RunDirectoryError, RunLock

__all__ = ["RunClaim", "RunDirectory", "RunDirectoryBusy", "RunDirectoryError", "RunLock"]
