"""Training SG + DG with the paper's recipe (section 3). Read in this order:

* :mod:`.config`: :class:`TrainConfig`, every training option and its default;
* :mod:`.data`: which frames train and validate, and sample ``i`` as a pure function of ``(seed, i)``;
* :mod:`.losses`: the loss terms and the discriminators' objective, pure functions of tensors;
* :mod:`.loop`: :func:`train`, the loop, top to bottom;
* :mod:`.validate`: both tasks on held-out frames during training;
* :mod:`.run_folder`: what a run writes (config, checkpoint, log, final weights, manifest entry).

``docs/training.md`` describes the recipe and this project's changes to it. Importing this
package loads only :mod:`.config` (no torch), so ``depthmt train --help`` stays fast; the rest
loads on first use.
"""

from .config import TrainConfig

__all__ = ["StepBatches", "TrainConfig", "TrainingStopped", "train"]


def __getattr__(name: str):
    if name in ("train", "TrainingStopped"):
        from . import loop

        return getattr(loop, name)
    if name == "StepBatches":
        from .data import StepBatches

        return StepBatches
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
