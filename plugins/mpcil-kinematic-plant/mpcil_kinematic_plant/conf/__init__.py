# A Python package so that Hydra's `pkg://mpcil_kinematic_plant.conf` search-path entry finds it
# (Hydra's package config source requires an __init__.py). The YAML files are package data.
