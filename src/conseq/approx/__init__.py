"""State approximators f(s, a): where an action takes the flange (thesis section 3.4.2, Appendix C).

Every approximator has one contract, :meth:`Approximator.predict`: given environment observations
``obs`` (..., obs_dim) and actions ``action`` (..., 3) it returns the predicted next flange position
(..., 3) [m] in ``base_link``, batched over any leading dimensions (for example P agents x K
candidate draws). Only the first six observation entries are read (theta 1-3 [rad] at
:data:`conseq.env.robot.JOINTS`, flange xyz [m] at :data:`conseq.env.robot.FLANGE`; every task's observation
starts that way), so one model serves all three tasks.

Models (see :data:`APPROXIMATORS` and :func:`make_approximator`):

``fk``
    Exact: ``step_flange(theta, clip(a, -1, 1))`` (:func:`conseq.env.robot.step_flange`), the
    environment's own step on the kinematic backend. Nothing to fit.
``mlp``
    The thesis's network (Appendix C, Tables C.1 and C.2), reproduced with its flaws: input the 9
    raw numbers (theta, xyz, a), hidden layers 50-25-5 with ReLU, dropout 0.1 after hidden layers 2
    and 3, 3 outputs through a ReLU (so a negative coordinate can never be predicted), Adam
    (lr 1e-3), batch 256, 400 batches (one pass over ~100,000 transitions), MSE on the raw next
    position.
``learned``
    This project's model: features (theta scaled to the joint range, sin/cos of theta, xyz, a),
    targets the normalised displacement (next - current xyz), SiLU MLP without an output
    activation, a small ensemble whose members are averaged, AdamW with a cosine learning-rate
    schedule over several epochs. See ``docs/approximators.md`` for the design and measurements.

Data come from :func:`collect_transitions` (random policy on the vector environment), fitting
returns the per-batch training loss (Figure 4.3) and :func:`evaluate` the per-sample Euclidean error
(Figure 4.4) and the agreement of the model's definition-1 decisions with ``fk``'s;
:func:`fit_to_dir`, :func:`evaluate_to_dir` and :func:`fit_and_evaluate` write models, loss
curves, per-sample errors and the two figures into a folder (``conseq approx`` and the study).

Randomness only through explicit ``numpy.random.Generator`` / ``torch.Generator`` objects built
from the seeds passed in.

Modules, one idea each: :mod:`~conseq.approx.data` (transitions), :mod:`~conseq.approx.base`
(the interface and ``fk``), :mod:`~conseq.approx.torch_model` (fitted models: prediction, the file
format), :mod:`~conseq.approx.mlp` and :mod:`~conseq.approx.learned` (the two networks),
:mod:`~conseq.approx.registry` (names, build, load), :mod:`~conseq.approx.evaluation`,
:mod:`~conseq.approx.pipeline` (fit/evaluate into a folder) and :mod:`~conseq.approx.figures`.
"""

from conseq.approx.base import STATE_DIM, Approximator, FKApproximator, fk_next_position
from conseq.approx.collect import SPLITS, collect_transitions
from conseq.approx.data import Transitions
from conseq.approx.evaluation import DEF1_THRESHOLD, Evaluation, evaluate
from conseq.approx.figures import density, save_error_figure, save_loss_figure
from conseq.approx.learned import FEATURE_DIM, EnsembleMLP, LearnedApproximator
from conseq.approx.mlp import MLPApproximator, ThesisMLP
from conseq.approx.pipeline import evaluate_to_dir, fit_and_evaluate, fit_to_dir
from conseq.approx.registry import APPROXIMATORS, load_approximator, make_approximator, provided_files
from conseq.approx.torch_model import FILE_KIND, FILE_VERSION, TorchApproximator, torch_init

__all__ = [
    "APPROXIMATORS",
    "DEF1_THRESHOLD",
    "FEATURE_DIM",
    "FILE_KIND",
    "FILE_VERSION",
    "SPLITS",
    "STATE_DIM",
    "Approximator",
    "EnsembleMLP",
    "Evaluation",
    "FKApproximator",
    "LearnedApproximator",
    "MLPApproximator",
    "ThesisMLP",
    "TorchApproximator",
    "Transitions",
    "collect_transitions",
    "density",
    "evaluate",
    "evaluate_to_dir",
    "fit_and_evaluate",
    "fit_to_dir",
    "fk_next_position",
    "load_approximator",
    "make_approximator",
    "provided_files",
    "save_error_figure",
    "save_loss_figure",
    "torch_init",
]
