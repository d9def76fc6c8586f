"""The SCENIC model: features and canonicalisation, scene and text conditioning, the denoiser,
the model bundle (one folder: model.safetensors + config.json) and the rollout pipeline.

Numeric core only: torch and numpy, no USD, no command line. Submodules:

* ``features``  goal-centric / first-frame canonicalisation, the 139-d features, ``Normalizer``
* ``scene``     ego-centric scene tokens (145-d per frame), ``HeightPatch`` lookups
* ``text``      all-MiniLM-L6-v2 encoder, embedding cache, PCA to 64-d, per-frame blending
* ``denoiser``  ``DenoiserConfig`` and the x0-predicting transformer
* ``bundle``    ``ModelBundle``, ``save_model``, ``load_model``
* ``pipeline``  ``ScenicPipeline``: autoregressive rollout over goals
* ``runtime``   ``make_runtime``: the denoiser on torch eager, torch.compile or onnxruntime (CPU default)
"""

from scenic_usd.model.bundle import ModelBundle, load_model, save_model
from scenic_usd.model.denoiser import Denoiser, DenoiserConfig
from scenic_usd.model.pipeline import GenerationResult, ProgressEvent, RolloutConfig, ScenicPipeline

__all__ = [
    "Denoiser", "DenoiserConfig", "ModelBundle", "load_model", "save_model",
    "ScenicPipeline", "RolloutConfig", "GenerationResult", "ProgressEvent",
]
