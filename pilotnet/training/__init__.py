"""Making and judging a model: training samples, augmentation, the training loop, evaluation.

`samples` picks frames from logs (10 fps, curves over-sampled) and splits them by recording;
`augment` is the paper's viewpoint transform with its label correction; `train` is the loop
(Adam on the MSE of 1/r, seeded, resumable); `evaluate` gives open-loop error, the paper's
autonomy, the shift test and saliency against ground truth; `simdrives` renders training samples
and closed-loop drives in the road world; `shipped` rebuilds the shipped model from nothing.
"""

from __future__ import annotations

from pilotnet._lazy import lazy_exports

_EXPORTS = {
    "TrainConfig": "pilotnet.training.train",
    "SampleSet": "pilotnet.training.samples",
}
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
__all__ = sorted(_EXPORTS)
