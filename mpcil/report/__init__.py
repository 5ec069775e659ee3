"""What people read from the tracked runs: Table 1's rows, selection, text formats and figures
(``table_*``), the d-over-sigma figures, the paper's findings as predicates with their statistics,
design, noise ceiling, generalisation questions and forest plots (``findings_*``), the learning
curves (``curves``), the HTML pages of
MLflow's artifact view and the UI's links into a sweep. The apps :mod:`mpcil.table` and
:mod:`mpcil.findings` print them.

May import: :mod:`mpcil.tracking`, :mod:`mpcil.metrics`, :mod:`mpcil.core`.
"""
