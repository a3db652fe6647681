"""The public path of :class:`TrainedPolicy` (``from conseq.policy import TrainedPolicy``), kept
since the package's first version; the code lives in :mod:`conseq.deploy.policy`."""

from conseq.deploy.policy import DEPLOYMENT_SELECTIONS, TrainedPolicy, read_policy_file

__all__ = ["DEPLOYMENT_SELECTIONS", "TrainedPolicy", "read_policy_file"]
