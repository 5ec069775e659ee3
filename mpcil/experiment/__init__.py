"""One experiment, a Table 1 row, as plain Python (paper sec. 4): the road, the plant and the
demonstrations, the training stages, the closed-loop lap, the metrics and their record in MLflow
(:mod:`~mpcil.experiment.pipeline`). No Hydra: :mod:`mpcil.config.build` makes its
:class:`~mpcil.experiment.pipeline.Row` from a composed config, and a Python user can make one by
hand.

May import: :mod:`mpcil.tracking`, :mod:`mpcil.algos`, :mod:`mpcil.sim` and every library layer
below them; :mod:`mpcil.report` only for the figures of a finished row.
"""
