"""The road, at its public path: ``from mpcil.track import Track`` (paper sec. 4.1).

:class:`Track` lives in :mod:`mpcil.core.track` with the rest of the paper's world; this module
keeps the name importable where users and plugin packages have always imported it.
"""

from mpcil.core.track import Track

__all__ = ["Track"]
