"""The public path of :class:`ConsequentialSAC` and :func:`make_vec_env` (``from conseq.sb3 import
ConsequentialSAC, make_vec_env``), kept since the package's first version; the code lives in
:mod:`conseq.deploy.sb3` and :mod:`conseq.deploy.sb3_vec`."""

from conseq.deploy.sb3 import ConsequentialSAC, ConseqVecEnv, make_vec_env

__all__ = ["ConseqVecEnv", "ConsequentialSAC", "make_vec_env"]
