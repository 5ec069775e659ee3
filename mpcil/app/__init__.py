"""The experiment app's Hydra side: the sweep callback (parent run, job claims, recap), one row as
plain Python (the pipeline), and what a sweeper's search returns. :mod:`mpcil.run` is its entry.

May import: :mod:`mpcil.config`, :mod:`mpcil.report`, :mod:`mpcil.tracking` and every library
layer below them.
"""
