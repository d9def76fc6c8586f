"""Training: the dataset reader, the loop (single process or ``torchrun`` DDP), safetensors
checkpoints and a synthetic dataset generator for tests.

``train(data_dir, out_dir, config_overrides)`` trains or resumes a run and exports
``<out>/model/`` (model.safetensors + config.json); ``load_model(path)`` loads a model, run or
checkpoint folder. Command line: ``scenic-usd train --data DATA --out OUT [--steps N] [--set k=v]``
(``torchrun ... -m scenic_usd.cli.main train ...`` for DDP).
"""

from scenic_usd.model.bundle import load_model
from scenic_usd.train.loop import TrainConfig, train

__all__ = ["TrainConfig", "train", "load_model"]
