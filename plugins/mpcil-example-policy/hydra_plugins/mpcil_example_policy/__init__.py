# Hydra imports every module under the `hydra_plugins` namespace package and registers the
# plugin classes it finds; this one lives in searchpath.py.
