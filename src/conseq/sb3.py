"""The public path of :class:`ConsequentialSAC` (``from conseq.sb3 import ConsequentialSAC``),
kept since the package's first version; the code lives in :mod:`conseq.deploy.sb3`."""

from conseq.deploy.sb3 import ConsequentialSAC

__all__ = ["ConsequentialSAC"]
