# A running Ray cluster through hydra-ray-launcher (pip install -e ".[ray]", in its own
# environment: docs/tracking.md, "Ray"). One CPU per job (threads=1). Give the head's address,
# e.g. hydra.launcher.ray.init.address=10.0.0.1:6379, or keep auto on a node of the cluster.
defaults:
  - ray

ray:
  init:
    address: auto
    # unset: hydra-ray-launcher otherwise sets it, and Ray refuses it when joining a cluster
    object_store_memory: null
  remote:
    num_cpus: 1
