# mpcil's Hydra config root, importable as the package `mpcil.conf` (mpcil/conf is a symlink
# here; a wheel ships a copy). Hydra needs this file: a console script such as `mpcil-run` has
# the module `mpcil.run` as its caller, so Hydra looks the configs up as `pkg://mpcil.conf`, and
# its package config source only accepts a package with an __init__.py.
